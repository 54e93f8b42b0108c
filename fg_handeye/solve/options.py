"""How to calibrate: the options every stage reads."""

from __future__ import annotations

from dataclasses import dataclass, field

from .graph import Params


@dataclass(frozen=True, kw_only=True)
class Options:
    """How to calibrate."""

    lm: Params = field(default_factory=Params)
    robust: bool = True           # consensus start + robust refinement + outlier rejection
    workers: int = 2              # processes for marker detection
    progress: bool = False        # a progress bar for marker detection
    #: orientations closer than this count as the same (translation stations); None: from the
    #: robot's noise (closed_form.translation_tolerance)
    translation_tol_deg: float | None = None
    #: the lens where the dataset gives none: auto (k1 k2 p1 p2 as a nuisance with a prior spanning
    #: real lenses, ``lens_choice.auto_lens``), none (pinhole), or estimate k1, k1k2 or plumb_bob
    #: (k1 k2 p1 p2) without a prior
    distortion: str = "auto"
