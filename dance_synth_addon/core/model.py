"""The loaded model and what a take is: Model (weights, network, skeleton, normalisation, styles,
seed clips, melody statistics), its per-path cache, and Motion (one generated take as arrays)."""
import os
from dataclasses import dataclass, field

import numpy as np

from . import features, weights as wmod
from .errors import InputError
from .skeleton import Skeleton
from .tclstm import TCLSTM


@dataclass
class Motion:
    """One take. local_rot (T, J, 4) quaternions (w, x, y, z), root_pos (T, 3) metres (Y-up,
    core's frame), contacts (T, 2) 0/1, produced dance melody line (T,) in m/s. lead_in: its
    first frames that are the given seed motion (a continuation's), 0 for a fresh take."""
    skeleton: Skeleton
    local_rot: np.ndarray
    root_pos: np.ndarray
    contacts: np.ndarray
    fps: float
    style: str
    seed: int
    take: int
    melody: np.ndarray
    requested: np.ndarray = None
    info: dict = field(default_factory=dict)
    lead_in: int = 0

    @property
    def frames(self):
        return self.local_rot.shape[0]

    @property
    def name(self):
        return f"{self.style}_s{self.seed}_t{self.take + 1}"


class Model:
    """The loaded weights: numpy network, skeleton, normalisation, styles, seeds, melody stats."""

    def __init__(self, path=None, loaded=None):
        """From a weights file, or from `loaded` = (tensors, meta) already in memory (the fine-tuner's
        current weights); either way through the same validation."""
        self.path = os.fspath(path or wmod.DEFAULT_PATH) if loaded is None else "<memory>"
        if loaded is None:
            tensors, meta = wmod.load(self.path)
        else:
            tensors, meta = loaded
            wmod.validate(tensors, meta, self.path)
        self.meta = meta
        self.cfg = meta["config"]
        self.net = TCLSTM(tensors, self.cfg)
        self.skel = Skeleton.from_dict(meta["skeleton"])
        self.fps = float(meta["fps"])
        self.styles = list(meta["styles"])
        self.mean = np.asarray(meta["norm_mean"], np.float32)
        self.std = np.asarray(meta["norm_std"], np.float32)
        self.control_scale = float(meta["control_scale"])
        self.melody_stats = meta["melody_stats"]
        self.stage_radius = dict(meta.get("sampling", {}).get("stage_radius", {}))
        self.jitter_share = dict(meta.get("sampling", {}).get("jitter_share", {}))
        self.step_interval = dict(meta.get("sampling", {}).get("step_interval", {}))
        self.pin_strength = dict(meta.get("sampling", {}).get("pin_strength", {}))
        self.still_z = dict(meta.get("sampling", {}).get("still_z", {}))
        self.reread_temperature = dict(meta.get("sampling", {}).get("reread_temperature", {}))
        self.beat_phase = bool(self.cfg.get("beat_phase", False))
        self.seed_frames = int(self.cfg["seed_frames"])
        self.seeds = tensors.get("seeds")
        self.seed_styles = tensors.get("seed_styles")
        self.D = self.net.D

    def style_index(self, style):
        if style not in self.styles:
            raise InputError(f"unknown style {style!r}; valid styles: {', '.join(self.styles)}")
        return self.styles.index(style)

    def seed_clips(self, style):
        si = self.style_index(style)
        if self.seeds is None:
            return None
        clips = self.seeds[self.seed_styles == si]
        return clips if len(clips) else None


_MODELS = {}


def load_model(path=None):
    """Cached Model per path (the add-on loads the bundled weights once)."""
    key = os.path.abspath(os.fspath(path or wmod.DEFAULT_PATH))
    m = _MODELS.get(key)
    if m is None or m._mtime != os.path.getmtime(key):
        m = Model(key)
        m._mtime = os.path.getmtime(key)
        _MODELS[key] = m
    return m


def seed_from_motion(model, local_rot, root_pos):
    """The user's own animation (on the dance skeleton, >= seed frames) -> seed feature frames."""
    n = model.seed_frames
    if local_rot.shape[0] < n:
        raise InputError(f"a seed motion needs at least {n} frames, got {local_rot.shape[0]}")
    x = features.encode(model.skel, local_rot[-n - 1:], root_pos[-n - 1:], model.fps)
    return x[-n:]

