# The paper's Case 0 and Table 2 sweep (section III). Units: m, m/s.
# The obstacle centre is ours: the paper says only "right in the pathway of the arm".
# It lies on the ray from joint 2 through the end effector of the nominal Hermite-Simpson
# plan at node 75 (where the folded arm unfolds toward the ball), 0.35 m from the nominal
# path, so Rs <= 0.3 leaves the nominal path untouched and Rs = 0.4 is the first active case.
release_position_m: [1.0, 0.5, 0.0]
release_velocity_m_s: [0.0, 0.0, 0.0]
start_state: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]   # [th1 w1 th2 w2 th3 w3], rad and rad/s
obstacle_center_m: [0.761, -1.058, -1.486]
sweep_radii_m: [0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0]
