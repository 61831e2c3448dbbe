# GENERATED from the parameter schema in rock_susceptibility.nodes.map_server -- do not edit by hand.
# Regenerate: python -m rock_msgs_py.params --write   (tables: docs/PARAMETERS.md)
# Susceptibility map server: publishes the prepared map layers and template edges (latched).
susceptibility_map_server:
  ros__parameters:
    # --- parameters ---
    directory: ''  # prepared susceptibility directory (holds susceptibility.json) (read-only)
    voxel_size_m: 0.0  # voxel size for downsampling the layers; 0 = all points [m] (read-only); [0.0, 100.0]
    layers: [joint_sets, planar, wedge, toppling]  # layers to publish (joint_sets, planar, wedge, toppling) (read-only)
    template: ''  # template.json (or its directory) for rock/template/edges; empty = look next to the directory (read-only)
    frame_id: slope  # frame of the published layers (read-only)
    edge_width_m: 0.05  # line width of the template edge marker [m]; [0.001, 10.0]
    layer_cache: true  # keep the layers as loaded (voxelised) in DIR/.cache/ and read them from there on the next start (checked against the input files and voxel_size_m, rebuilt when stale or corrupt); false = parse the PLYs every time (read-only)
