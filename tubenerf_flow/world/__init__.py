"""The PyBullet world that stands in for the real flight (DESIGN.md, "The world").

Modules (import them directly; this package imports nothing heavy):

* :mod:`~tubenerf_flow.world.params`: :class:`MultirotorParams`, the vehicle and its low-level loops.
* :mod:`~tubenerf_flow.world.multirotor`: :class:`World`, the nonlinear multirotor with wind.
* :mod:`~tubenerf_flow.world.disturbances`: wind W_T, sensing noise V_T, the initial state.
* :mod:`~tubenerf_flow.world.textures` and :mod:`~tubenerf_flow.world.scene`: the procedural room.
* :mod:`~tubenerf_flow.world.renderer`: TinyRenderer images from an OpenCV pose and intrinsics.
* :mod:`~tubenerf_flow.world.rollout`: :func:`fly`, the closed loop shared by the stages.
"""
