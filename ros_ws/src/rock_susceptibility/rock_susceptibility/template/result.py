"""What the template build returns (:func:`.pipeline.build`), read by the report (:mod:`.report`)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from rock_geometry.template import EdgeTemplate
from rock_susceptibility.template.planes import StructuralPlane
from rock_susceptibility.template.prosp import EdgeSet
from rock_susceptibility.template.tir import TIR
from rock_susceptibility.template.vgsi import VgsiResult


@dataclass
class BuildResult:
    """Everything the build made: the template, the sweep, the TIR, face assignment and timings [s]."""

    template: EdgeTemplate
    vgsi: VgsiResult
    tir: TIR
    planes: dict[int, StructuralPlane]
    face_plane: NDArray[np.int64]
    edges: EdgeSet
    timings: dict[str, float] = field(default_factory=dict)
    shading: str = ""
    report_path: Path | None = None
