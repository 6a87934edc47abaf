# The marker layout: the one place both the target model (dt2c_drake.models) and the
# detector (dt2c_drake.perception) read. Positions in {T} (x right, y up as seen from in front,
# z out of the board); a marker's own frame has the same axes at its centre (OpenCV's ArUco
# convention), so its corners are centre + (-l/2, l/2), (l/2, l/2), (l/2, -l/2), (-l/2, -l/2).
dictionary: DICT_4X4_50
edge_m: 0.2
markers:
  - {id: 0, centre_T: [-0.27, 0.17]}
  - {id: 1, centre_T: [0.27, 0.17]}
  - {id: 2, centre_T: [0.27, -0.17]}
  - {id: 3, centre_T: [-0.27, -0.17]}
