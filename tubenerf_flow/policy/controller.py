"""The trained student as a closed-loop controller: one camera frame and measurements in, u out.

The rollout code calls it at the expert's rate (T_s = 0.1 s, 10 Hz).
"""

from __future__ import annotations

import copy

import cv2
import numpy as np
import torch

from tubenerf_flow.policy.net import N_OTHER, PolicyConfigError, Student, images_to_tensor
from tubenerf_flow.frames import NX


class StudentController:
    """u_t = pi_theta(I_t, X_des_t, o_other_t) for one step, on ``device``, in eval mode.

    Holds its own eval-mode copy of ``model``, so training the original later does not change it.
    """

    def __init__(self, model: Student, device: str | torch.device = "cpu"):
        self.device = torch.device(device)
        self.model = copy.deepcopy(model).to(self.device).eval()
        self.config = model.config

    def resize(self, image: np.ndarray) -> np.ndarray:
        """(H, W, 3) uint8 at any size -> the network's size (cv2.INTER_AREA), unchanged if it fits."""
        h, w = self.config.image_hw
        if image.shape[:2] == (h, w):
            return image
        return cv2.resize(image, (w, h), interpolation=cv2.INTER_AREA)

    @torch.inference_mode()
    def step(self, image: np.ndarray, x_des: np.ndarray, o_other: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(u (3,), x_hat (8,)) float64 from image (H,W,3) uint8 RGB, x_des (N+1,8), o_other (6,)."""
        image = np.asarray(image)
        if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
            raise PolicyConfigError(f"image {image.dtype}{image.shape}: expected (H, W, 3) uint8 RGB")
        x_des = np.asarray(x_des, dtype=np.float32)
        o_other = np.asarray(o_other, dtype=np.float32)
        if x_des.shape != (self.config.horizon_points, NX) or o_other.shape != (N_OTHER,):
            raise PolicyConfigError(f"x_des {x_des.shape}, o_other {o_other.shape}: expected "
                                    f"({self.config.horizon_points}, {NX}) and ({N_OTHER},)")
        img = images_to_tensor(np.ascontiguousarray(self.resize(image))[None]).to(self.device)
        u, x_hat = self.model(img, torch.from_numpy(x_des)[None].to(self.device),
                              torch.from_numpy(o_other)[None].to(self.device))
        return u[0].double().cpu().numpy(), x_hat[0].double().cpu().numpy()

    def __call__(self, image: np.ndarray, x_des: np.ndarray, o_other: np.ndarray) -> np.ndarray:
        """u (3,) = [roll_cmd_rad, pitch_cmd_rad, thrust_ms2] for one control step."""
        return self.step(image, x_des, o_other)[0]
