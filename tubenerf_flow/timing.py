"""The paper's clock, written once for every layer: the control period T_s, the RTMPC's horizon N
and the 30 s episode (paper Sec. V). Imports nothing: a stage module may read it at load time.
"""

CONTROL_HZ = 10
"""Rate of the expert, the estimator and the student (Hz)."""
TS_S = 1 / CONTROL_HZ
"""T_s: the control period (0.1 s); u is held over it."""
HORIZON = 30
"""N: the RTMPC's prediction steps (3 s at T_s); the student sees the N + 1 reference points."""
EPISODE_S = 30.0
"""Duration of the reference trajectories T1 and T2 (s)."""
EPISODE_STEPS = round(EPISODE_S * CONTROL_HZ)
"""Control steps of a whole episode (300): the most a demonstration, a task or an evaluation flies."""
