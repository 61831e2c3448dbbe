"""Rock discontinuity characterisation (DSE method, paper §2.2; Riquelme et al. 2014).

Pipeline: :func:`local_planes` (k-NN PCA, coplanarity, outward normals) → :func:`detect_sets` (axial
spherical KDE of poles, peaks, assignment cone) → :func:`cluster_set_planes` (DBSCAN per set, co-planar
merge, plane geometry) → set statistics (Fisher K, share, spacing, persistence).  :func:`run_pipeline`
runs them all, :func:`write_outputs` writes ``joint_sets.json``, ``segmented_cloud.ply``, figures and a
report; :func:`load_joint_sets` reads the JSON back (format_version 1).
"""

from rock_geometry.errors import FormatVersionError
from rock_susceptibility.discontinuities.local_planes import LocalPlanes, local_planes
from rock_susceptibility.discontinuities.outputs import JointSetsError, load_joint_sets, write_outputs
from rock_susceptibility.discontinuities.pipeline import (
    DiscontinuityConfig,
    DiscontinuityResult,
    JointSet,
    run_pipeline,
)
from rock_susceptibility.discontinuities.planes import Plane, cluster_set_planes, dbscan
from rock_susceptibility.discontinuities.sets import assign_to_sets, detect_sets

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
    "local_planes",
    "run_pipeline",
    "write_outputs",
]
