# Paper §IV-B "Finding the fastest route": two ways to the goal. The short one crosses a soft
# foam board (8 cm thick, as the foam dataset's paper cases); the long one is hard floor all the
# way round a wall. Loaded (5 kg payload) the side wheels would sink past the 15 mm clearance
# (FEM 1.94 cm), so the foam is an obstacle; unloaded (1.25 cm) the robot takes the short way
# over it (slower on foam, still faster overall).
cell_m: 0.1
size_m: [5.0, 4.0]
speed_m_s: 0.3          # Turtlebot 2 cruising speed on hard floor
start_m: [0.5, 0.5]
goal_m: [4.5, 0.5]
regions:
  - name: wall
    kind: wall
    box_m: [1.5, 1.0, 3.5, 3.0]
  - name: foam_board
    kind: foam
    box_m: [2.0, 0.0, 3.0, 1.0]
    material: pu_foam_soft
    thickness_m: 0.08
    speed_m_s: 0.2      # slower on soft ground
