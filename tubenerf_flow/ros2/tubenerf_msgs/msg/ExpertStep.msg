# One step t of the output-feedback RTMPC expert (Tube-NeRF demonstration), at the MPC rate (10 Hz).
# The same fields as the tubenerf.ExpertStep JSON schema of the Foxglove contract.
#
# State layout [px, py, pz, vx, vy, vz, roll, pitch]: position m and velocity m/s in the world
# frame (z up), roll and pitch rad (R = Rz(0) Ry(pitch) Rx(roll), body FLU).
# Input layout [roll_cmd, pitch_cmd, thrust]: roll and pitch commands rad, thrust m/s^2
# (mass-normalized collective thrust minus g, 0 at hover).

# header.stamp: time of the step (the measurement o_bar was taken); header.frame_id: the world frame
std_msgs/Header header

# Index t of the step in the demonstration
uint32 step

# Expert measurement o_bar_t = C x_t + v_t (C = I), state layout
float64[8] o_bar

# Applied input u_t = u_bar*_t + K (x_hat_t - x_bar*_t) (ancillary controller), input layout
float64[3] u

# Safe nominal input u_bar*_t = u_bar*_{0|t} of the RTMPC, input layout
float64[3] u_bar

# Safe nominal state x_bar*_t = x_bar*_{0|t} of the RTMPC, state layout
float64[8] x_bar

# Reference X^des_t = {x^des_{0|t}, ..., x^des_{N|t}}: (N+1) rows of 8, row-major, N fixed for the flight
float64[] x_des

# Estimated state x_hat_t of the observer, state layout
float64[8] x_hat

# True state x_t: 8 values in simulation, empty on a real robot (then on every step)
float64[] x_true

# Wall-clock time of the RTMPC solve, ms (NaN on every step when not measured: it is optional)
float64 solve_ms
