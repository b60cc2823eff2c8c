"""The expert: output-feedback robust tube MPC (paper Sec. IV-A and V).

Modules (import them directly; this package imports nothing heavy):

- ``model``: hover-linearized multirotor (Kamel et al. 2017), ZOH at Ts = 0.1 s.
- ``sets``: axis-aligned boxes with Minkowski sum, Pontryagin difference, linear maps.
- ``tube``: LQR K and P, observer L, Monte-Carlo tube S, Z, tightened X̄, Ū (``design_tube``).
- ``rtmpc``: the RTMPC QP in OSQP (built once, warm-started) and in CVXPY (oracle), ancillary law.
- ``expert``: ``Expert.act(t, ō)``: QP, ancillary controller, observer update.
- ``trajectories``: T1 lemniscate and T2 circle references.
- ``simulate``: a linear closed loop for tests and benchmarks.
"""
