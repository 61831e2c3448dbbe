"""The site's recorded specification (``Site.spec``, the ``spec`` entry of ``ground_truth.json``).

The generator (:func:`rock_sim.dfn.generate_dfn_site`) is configured by :class:`~rock_sim.dfn.DfnSpec`; it
records the part every consumer of a site reads (joint-set means, camera, tolerances, sampling) as a
:class:`SiteSpec`, which :func:`~rock_sim.site_io.load_site` reads back.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from rock_geometry.errors import ConfigError


class SiteError(ConfigError):
    """A synthetic site specification or directory is invalid."""


@dataclass
class JointSetSpec:
    """One joint set as recorded in a site.

    Attributes:
        dip_deg, dip_direction_deg: mean orientation [deg].
        spacing_m: mean normal spacing of the set's planes [m].
        persistence_m: mean trace length of the set [m].
        roughness_m: std of the small-scale normal displacement of its surfaces in the cloud [m].
        dispersion_deg: orientation scatter of individual planes about the mean [deg].
    """

    dip_deg: float
    dip_direction_deg: float
    spacing_m: float
    persistence_m: float
    roughness_m: float = 0.0
    dispersion_deg: float = 3.0


@dataclass
class SiteSpec:
    """What a generated site records of its configuration; deterministic given ``seed``.

    Lengths in metres, angles in degrees.  ``width_m`` x ``height_m`` is the cliff face;
    ``main_face_*`` its mean orientation; ``tolerance_deg`` / ``ambiguity_deg`` the kinematic
    tolerance and the band around a decision boundary in which the ground truth calls a facet ambiguous;
    ``camera_*`` the site camera and the predefined pose in front of the TIR (``tir_height_m`` high).
    ``hole_fraction``, ``wing_m`` and ``crest_m`` are 0 for a DFN site (no cloud holes, no surround);
    sites written by the retired generator had them.
    """

    seed: int = 0
    width_m: float = 20.0
    height_m: float = 18.0
    joint_sets: list[JointSetSpec] = field(default_factory=list)
    point_spacing_m: float = 0.03
    noise_m: float = 0.004
    hole_fraction: float = 0.0
    main_face_dip_deg: float = 75.0
    main_face_dip_direction_deg: float = 180.0
    texel_m: float = 0.01
    tolerance_deg: float = 20.0
    ambiguity_deg: float = 3.0
    camera_distance_m: float = 6.0
    camera_height_m: float = 1.7
    camera_width: int = 640
    camera_height: int = 480
    camera_focal_px: float = 525.0
    tir_height_m: float = 4.0
    wing_m: float = 0.0
    crest_m: float = 0.0
    make_cloud: bool = True
