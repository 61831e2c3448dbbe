"""Rock discontinuity characterisation (DSE method, paper §2.2; Riquelme et al. 2014).

Pipeline: :func:`local_planes` (k-NN PCA, coplanarity, outward normals) → :func:`detect_sets` (axial
spherical KDE of poles, peaks, assignment cone) → :func:`cluster_set_planes` (DBSCAN per set, co-planar
merge, plane geometry) → set statistics (Fisher K, share, spacing, persistence).  :func:`run_pipeline`
runs them all, :func:`write_outputs` writes ``joint_sets.json``, ``segmented_cloud.ply``, figures and a
report; :func:`load_joint_sets` reads the JSON back (format_version 1, :mod:`.sets_file`).

The names resolve on first use (PEP 562), so a reader of ``joint_sets.json`` (the field view) imports
:mod:`.sets_file` without the pipeline's numba kernels and matplotlib. The function ``local_planes`` is
not among them (a lazy name would collide with its submodule's): import it from :mod:`.local_planes`.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from rock_geometry.lazy import lazy_names

if TYPE_CHECKING:
    from rock_geometry.errors import FormatVersionError
    from rock_susceptibility.discontinuities.local_planes import LocalPlanes
    from rock_susceptibility.discontinuities.outputs import write_outputs
    from rock_susceptibility.discontinuities.pipeline import (
        DiscontinuityConfig,
        DiscontinuityResult,
        JointSet,
        run_pipeline,
    )
    from rock_susceptibility.discontinuities.planes import Plane, cluster_set_planes, dbscan
    from rock_susceptibility.discontinuities.sets import assign_to_sets, detect_sets
    from rock_susceptibility.discontinuities.sets_file import JointSetsError, load_joint_sets

#: public name -> the module that defines it, imported on first use
_LAZY = {
    "FormatVersionError": "rock_geometry.errors",
    "LocalPlanes": ".local_planes",
    "write_outputs": ".outputs",
    "DiscontinuityConfig": ".pipeline",
    "DiscontinuityResult": ".pipeline",
    "JointSet": ".pipeline",
    "run_pipeline": ".pipeline",
    "Plane": ".planes",
    "cluster_set_planes": ".planes",
    "dbscan": ".planes",
    "assign_to_sets": ".sets",
    "detect_sets": ".sets",
    "JointSetsError": ".sets_file",
    "load_joint_sets": ".sets_file",
}


__getattr__ = lazy_names(__name__, _LAZY, globals())


__all__ = [
    "DiscontinuityConfig",
    "DiscontinuityResult",
    "FormatVersionError",
    "JointSet",
    "JointSetsError",
    "LocalPlanes",
    "Plane",
    "assign_to_sets",
    "cluster_set_planes",
    "dbscan",
    "detect_sets",
    "load_joint_sets",
    "run_pipeline",
    "write_outputs",
]
