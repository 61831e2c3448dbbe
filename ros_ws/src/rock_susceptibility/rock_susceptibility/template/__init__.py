"""Tracking template (paper §2.3–2.4): TIR, VGSI search, Pro-SP / CENTER / ALL templates, ViSP ``.cao`` I/O.

Modules: :mod:`.model` (``EdgeTemplate``, ``save_template`` / ``load_template``,
``template_line_list``), :mod:`.tir` (Tracking Initialization Rectangle, camera path),
:mod:`.planes` (dominant planes, face assignment), :mod:`.views` (rendering),
:mod:`.vgsi` (synthetic images and scores), :mod:`.prosp` (Pro-SP contours),
:mod:`.baselines` (ALL / CENTER), :mod:`.cao` (ViSP .cao I/O), :mod:`.report`,
:mod:`.pipeline` (``build`` / ``build_template``).  Only :mod:`.model` is imported here.
"""

from rock_geometry.template import (
    FORMAT_VERSION,
    EdgeTemplate,
    TemplateError,
    camera_dict,
    edge_lengths,
    from_segments,
    load_template,
    save_template,
    template_line_list,
    visible_edges,
)

__all__ = [
    "FORMAT_VERSION",
    "EdgeTemplate",
    "TemplateError",
    "camera_dict",
    "edge_lengths",
    "from_segments",
    "load_template",
    "save_template",
    "template_line_list",
    "visible_edges",
]
