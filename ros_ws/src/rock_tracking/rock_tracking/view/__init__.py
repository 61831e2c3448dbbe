"""Pure cores of the field view (issue 22): tap-to-query, field notes, the initialisation guide.

- :mod:`.query`: :class:`~.query.SiteQuery` — ``SiteQuery.load(site_dir).query(T_slope_camera, camera, u, v)``
  casts the ray through a pixel into the site mesh and answers joint set, plane, dip / dip direction,
  susceptibility per mechanism and distance (:class:`~.query.QueryResult`).
- :mod:`.notes`: :class:`~.notes.NoteStore` — field notes in the slope frame (+ survey CRS), a
  versioned JSON file; GeoJSON (WGS84) / CSV export (``rockar notes export``, :mod:`.cli_notes`).
- :mod:`.guide`: :func:`~.guide.guide_hint` — "move 2.0 m left, turn 10° right" towards the init pose.

None of these import rclpy; the ROS conversions live in :mod:`rock_msgs_py.view_msgs`.
"""
