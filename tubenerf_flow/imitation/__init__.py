"""Imitation learning from the tube MPC expert: the paper's methods as code.

One module per role:

- :mod:`.methods`    the method names (``train.method``), what each does, the environments;
- :mod:`.world_sim`  the built-in world's closed loop: room, multirotor, world camera, expert;
- :mod:`.nerf_sim`   the NeRF-camera simulator: PyBullet dynamics, images from the NeRF;
- :mod:`.collect`    new demonstrations: the expert, or the student with the expert in shadow mode;
- :mod:`.augment`    tube-guided sampling: states in x̄* ⊕ Z, ancillary actions, real views;
- :mod:`.trainset`   the one writer of augmented, randomized training shards (every round);
- :mod:`.rounds`     the multi-round loop (collect, write, update the policy, score);
- :mod:`.evaluation` closed-loop episodes against the expert, and their summary;
- :mod:`.tube_views` the NeRF camera against the world's at states inside the tube (nerf's psnr_tube_db);
- :mod:`.plots`      the PNG and Markdown reports.

Importing the package or :mod:`.methods` is cheap (no numpy): stage modules read names from it.
"""
