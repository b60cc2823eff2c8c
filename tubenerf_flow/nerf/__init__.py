"""The radiance field of the environment (paper Sec. V-A (iv), (v)): fitted from the onboard
frames, rendered at novel poses for data augmentation and as a NeRF-camera simulator.

Pure PyTorch (CPU or CUDA, no compiled extensions): a coarse-to-fine sparse voxel grid of
density and colour with an occupancy grid for empty-space skipping.

- :mod:`.rays` camera rays through the OPENCV distortion model (pixel centres at +0.5);
- :mod:`.field` the field, the scene box, the occupancy and distance grids;
- :mod:`.march` ray marching (jumps through free space, windows of occupied samples), compositing;
- :mod:`.config` ``NerfConfig`` and ``NerfError`` (no torch: the nerf stage's Params extends it);
- :mod:`.train` ``fit``;
- :mod:`.render` ``render`` (uint8 images at any resolution), ``psnr``, ``ssim``;
- :mod:`.io` ``save`` / ``load`` (a state dict and JSON).

Import the submodules directly; this package imports nothing heavy.
"""
