# Defaults of the susceptibility_map_server node (rock_susceptibility/nodes/map_server.py).
susceptibility_map_server:
  ros__parameters:
    directory: ""            # output of `rockar prepare susceptibility --out DIR` (required)
    voxel_size_m: 0.0        # voxel downsampling for the tablet [m]; 0 = every point
    layers: [joint_sets, planar, wedge, toppling]
    template: ""             # template.json or its directory; empty = DIR/template.json or DIR/../template/
    frame_id: slope
    edge_width_m: 0.05       # LINE_LIST width of rock/template/edges [m]
