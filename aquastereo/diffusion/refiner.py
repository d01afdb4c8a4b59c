"""The refiner: a DDIM loop over SD 1.5 + ControlNet-depth for both views of a pair at once.

Modes:

- ``hybrid`` (img2img): the physical render is encoded, noised to the step
  that ``strength`` gives, and denoised; geometry and water optics come from
  the render, the diffusion adds realism.
- ``diffusion`` (the paper's pipeline): generation from noise, conditioned on
  the prompt's text and on depth from the clean pair's disparity.

Both views run in one batch (with classifier-free guidance, [uncond L, uncond
R, cond L, cond R]). The initial noise is shared (:mod:`.noise`); DDIM with
eta 0 adds none of its own. The ControlNet residuals pass through the
LR-consistency module (:mod:`.consistency`) before they reach the UNet;
cross-view attention (:mod:`.attention`) is switchable. Images are padded
(edge) to the size multiple the VAE and UNet need and cropped back; the
padding is recorded.

Shapes: images H x W x 3 float32 sRGB in [0, 1]; disparity H x W, image pixels.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from .consistency import modulate_residuals
from .control import control_images
from .noise import pair_noise
from .settings import RefineSettings  # noqa: F401 - re-exported: the refiner's settings

@dataclass
class Refined:
    left: np.ndarray
    right: np.ndarray
    info: dict[str, Any]  # the record (deterministic: no timings)
    seconds: float = 0.0


def _pad(img: np.ndarray, multiple: int) -> tuple[np.ndarray, tuple[int, int]]:
    h, w = img.shape[:2]
    ph, pw = (-h) % multiple, (-w) % multiple
    if ph or pw:
        pad = ((0, ph), (0, pw)) + ((0, 0),) * (img.ndim - 2)
        img = np.pad(img, pad, mode="edge")
    return img, (ph, pw)


class Refiner:
    """Refines pairs with loaded :class:`~.weights.Components` under :class:`RefineSettings`."""

    def __init__(self, components, settings: RefineSettings, device: str = "cpu") -> None:
        settings.validate()
        self.components, self.settings, self.device = components, settings, device

    def _install_attention(self) -> list:
        """This refiner's self-attention on the UNet (the components may be shared by refiners with other
        settings, so it is set before every pair); returns the cross-view processors."""
        if self.settings.cross_view == "off":
            from diffusers.models.attention_processor import AttnProcessor2_0

            self.components.unet.set_attn_processor(AttnProcessor2_0())
            return []
        from .attention import install_cross_view

        return install_cross_view(self.components.unet, self.settings.epipolar_band if self.settings.cross_view == "epipolar" else None)

    def _text(self, prompt: str):
        import torch

        tok = self.components.tokenizer
        ids = tok([self.settings.negative_prompt, prompt], padding="max_length", max_length=tok.model_max_length,
                  truncation=True, return_tensors="pt").input_ids.to(self.device)
        with torch.no_grad():
            emb = self.components.text_encoder(ids)[0]
        return emb  # [uncond, cond]

    def refine(self, left: np.ndarray, right: np.ndarray, disparity_left: np.ndarray, disparity_right: np.ndarray,
               prompt: str, seed: int) -> Refined:
        """Refine one pair (``left``/``right`` used by the hybrid mode); deterministic in ``seed`` on CPU."""
        import torch

        t0 = time.perf_counter()
        s, c = self.settings, self.components
        h, w = disparity_left.shape
        mult = c.size_multiple
        imgs = [_pad(np.asarray(x, dtype=np.float32), mult)[0] for x in (left, right)]
        dl, pad = _pad(np.asarray(disparity_left, dtype=np.float32), mult)
        dr, _ = _pad(np.asarray(disparity_right, dtype=np.float32), mult)
        H, W = dl.shape
        ctrl_l, ctrl_r, ctrl_info = control_images(dl, dr)
        dev = torch.device(self.device)
        to_t = lambda a: torch.from_numpy(np.ascontiguousarray(a)).permute(2, 0, 1).float()  # noqa: E731
        control = torch.stack([to_t(ctrl_l), to_t(ctrl_r)]).to(dev)
        factor = c.vae_factor
        lh, lw = H // factor, W // factor
        noise_l, noise_r, matched = pair_noise((1, c.unet.config.in_channels, lh, lw), dr, factor, seed,
                                               s.noise == "shared", s.noise_warp)
        noise = torch.cat([noise_l, noise_r]).to(dev)
        cross = self._install_attention()
        from .attention import latent_shape

        shape = latent_shape(cross, (lh, lw))  # the processors know this pair's latent size while it is refined
        lr_cache: dict = {}  # the LR module's latent disparities of this pair, per level
        sched = c.scheduler
        sched.set_timesteps(s.steps, device=dev)
        timesteps = sched.timesteps
        scaling = getattr(c.vae.config, "scaling_factor", 0.18215)
        with shape, torch.no_grad():
            if s.mode == "hybrid":
                start = s.steps - int(s.steps * s.strength)
                timesteps = timesteps[start:]
                pixels = torch.stack([to_t(imgs[0]), to_t(imgs[1])]).to(dev) * 2 - 1
                z0 = c.vae.encode(pixels).latent_dist.mean * scaling
                z = sched.add_noise(z0, noise, timesteps[:1])
            else:
                z = noise * sched.init_noise_sigma
            emb = self._text(prompt)
            cfg = s.guidance > 1.0
            text = torch.cat([emb[:1].expand(2, -1, -1), emb[1:].expand(2, -1, -1)]) if cfg else emb[1:].expand(2, -1, -1)
            cond = torch.cat([control, control]) if cfg else control
            masks = []
            for t in timesteps:
                zin = torch.cat([z, z]) if cfg else z
                zin = sched.scale_model_input(zin, t)
                down, mid = c.controlnet(zin, t, encoder_hidden_states=text, controlnet_cond=cond,
                                         conditioning_scale=s.control_scale, return_dict=False)
                if s.lr_module:
                    res, m = modulate_residuals(list(down) + [mid], dl, dr, (H, W), s.lr, lr_cache)
                    down, mid = res[:-1], res[-1]
                    masks.append(m)
                eps = c.unet(zin, t, encoder_hidden_states=text, down_block_additional_residuals=down,
                             mid_block_additional_residual=mid).sample
                if cfg:
                    eps_u, eps_c = eps.chunk(2)
                    eps = eps_u + s.guidance * (eps_c - eps_u)
                z = sched.step(eps, t, z, eta=0.0).prev_sample
            out = (c.vae.decode(z / scaling).sample.clamp(-1, 1) + 1) / 2
        arr = out.permute(0, 2, 3, 1).float().cpu().numpy()[:, :h, :w]
        info = {"settings": s.to_dict(), "seed": int(seed), "denoising_steps": int(len(timesteps)),
                "padding": {"bottom": int(pad[0]), "right": int(pad[1]), "multiple": int(mult)},
                "noise_matched_share": matched, "control": ctrl_info, "weights": c.record,
                "lr_mask_mean": float(np.mean(masks)) if masks else None}
        return Refined(np.ascontiguousarray(arr[0]), np.ascontiguousarray(arr[1]), info, time.perf_counter() - t0)
