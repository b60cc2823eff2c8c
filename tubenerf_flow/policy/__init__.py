"""The student policy pi_theta and its training (no heavy imports here: import the modules).

- ``policy.net``: :class:`Student` (SqueezeNet-1.1-BN or small BN CNN encoder + MLP; heads u and
  x_hat), :class:`StudentConfig`, :class:`NormStats`, ``save_student`` / ``load_student``.
- ``policy.dataset``: the ``tubenerf-trainset/1`` shard format, ``ShardWriter`` (numpy alone).
- ``policy.loader``: ``ShardDataset``, which streams it into training (torch).
- ``policy.train``: ``train_student`` (BC; DAgger / Tube-NeRF updates continue from a state dict),
  ``TrainConfig``, ``fit_norm_stats``, ``plot_curves``.
- ``policy.export``: ``export_onnx`` (checked against PyTorch), ``OnnxPolicy``.
- ``policy.controller``: ``StudentController``, the closed-loop callable.
"""
