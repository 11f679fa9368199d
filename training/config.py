"""The one training configuration: saved into every checkpoint and into the exported weights."""
import dataclasses
from dataclasses import dataclass, field


@dataclass
class Config:
    fps: float = 30.0
    # model (paper, section 4.1)
    channels: int = 128             # residual block width
    code: int = 512                 # summed skip outputs -> motion controllable feature m_t
    input_kernel: int = 3           # the two Conv1D+ReLU input layers
    res_kernel: int = 2
    dilations: tuple = (1, 2, 4, 8, 16, 1, 2, 4, 8, 16)   # 10 residual control blocks
    lstm_hidden: int = 512
    lstm_layers: int = 2
    control_points: int = 12
    log_sigma_min: float = -5.0
    log_sigma_max: float = 2.0
    # training (paper, section 4.2)
    seq_len: int = 600
    seed_frames: int = 30
    batch: int = 128
    epochs: int = 500
    lr: float = 4e-4
    lr_drop_at: float = 0.6         # lr / 10 at 60 % of the epochs
    smooth_weight: float = 0.1
    contact_weight: float = 1.0
    control_p: float = 0.5          # mixed training: control present with p = 0.5
    beat_phase: bool = False        # a beat-phase control input (2 channels: sin, cos), beyond the paper
    beat_phase_p: float = 0.5       # share of training windows given their dance's beat phase
    phase_warmup_until: int = 0     # before this epoch only the beat-phase inputs' weights train (at lr)
    noise_sigma: float = 0.05       # on input and target, in normalised units
    input_dropout: float = 0.4
    grad_clip: float = 1.0
    max_minutes: float = 0.0        # stop (with a checkpoint) after this wall time; 0 = no limit
    seed: int = 0
    styles: tuple = ("waltz", "rumba", "chacha", "tango", "modern", "salsa")
    preset: str = "paper"
    notes: dict = field(default_factory=dict)

    def to_dict(self):
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d):
        d = dict(d)
        for k in ("dilations", "styles"):
            if k in d:
                d[k] = tuple(d[k])
        known = {f.name for f in dataclasses.fields(cls)}
        return cls(**{k: v for k, v in d.items() if k in known})


_CPU = Config(preset="cpu", lstm_hidden=256, seq_len=240, batch=32, epochs=150, max_minutes=95.0)

PRESETS = {
    "paper": Config(),
    # 2 CPU cores, ~100 minutes: shorter windows and batches, a narrower LSTM, fewer epochs.
    "cpu": _CPU,
    # (smaller shapes were tried and not shipped: docs/experiments.md)
    # for tests: seconds
    "tiny": Config(preset="tiny", channels=16, code=32, dilations=(1, 2, 4), lstm_hidden=16,
                   seq_len=64, seed_frames=8, batch=4, epochs=3, lr=3e-3, lr_drop_at=0.9),
}


def get(name, **overrides):
    c = dataclasses.replace(PRESETS[name])
    return dataclasses.replace(c, **overrides)
