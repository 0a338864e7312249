# Robustness map of Case III (docs/sweeps.md shows its map): one push, the first of case3.yaml
# (1.0-3.0 s, 0.2 s ramps), moved over links 2-7 at 0.1 m along each link frame's z, with
# 5 magnitudes from 10 to 50 N in 2 directions (world +y, sideways, and world +x, forward),
# for the prioritized controller-observer and Khatib's OSC. The runs end at 3 s, before
# case3's other pushes: 6 x 10 x 2 = 120 points.
#   drake-prioctl sweep sweeps/push_map.yaml --out out/push_map
scenario: case3
duration: 3.0
controllers: [prioritized, osc]
grid:
  pushes[0].body: [lwr_2_link, lwr_3_link, lwr_4_link, lwr_5_link, lwr_6_link, lwr_7_link]
  pushes[0].force:
    - [0.0, 10.0, 0.0]
    - [0.0, 20.0, 0.0]
    - [0.0, 30.0, 0.0]
    - [0.0, 40.0, 0.0]
    - [0.0, 50.0, 0.0]
    - [10.0, 0.0, 0.0]
    - [20.0, 0.0, 0.0]
    - [30.0, 0.0, 0.0]
    - [40.0, 0.0, 0.0]
    - [50.0, 0.0, 0.0]
  pushes[0].point: [[0.0, 0.0, 0.1]]
