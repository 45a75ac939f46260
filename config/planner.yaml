# Default parameters of planner_node (ros2 launch dcnlp_planner planner.launch.py).
# Units: m, s, N m. Parameters marked (start-up) shape the compiled NLP and cannot change at
# run time; the others can be set with `ros2 param set` and are validated on set.
# `/**` applies the file to the node whatever its namespace and name (launch namespace:=,
# ros2 run ... -r __ns:=, -r __node:=), the ROS 2 convention for a package's shipped config.
/**:
  ros__parameters:
    base_frame: base_link            # frame of releases, obstacles and outputs (no tf2)
    joint_names: [joint1, joint2, joint3]
    segments: 30                     # (start-up) collocation segments n (30: the most catches in the simulated cell)
    scheme: hermite-simpson          # (start-up) hermite-simpson | trapezoidal | euler
    collision: links                 # (start-up) links | points (the paper's eq. 8)
    max_obstacles: 4                 # (start-up) sphere slots in the NLP
    solver.tol: 1.0e-8               # (start-up) IPOPT tolerance
    solver.max_iter: 200             # (start-up)
    solver.max_cpu_time_s: 0.3       # (start-up)
    solver.derivatives: compiled     # (start-up) compiled C cached on disk, or sx
    solver.nlp_solver: sqp           # (start-up) sqp | ipopt | fatrop (sqp, fatrop fall back to ipopt)
    solver.update_solver: newton     # (start-up) updates: newton (our Newton step; fatrop where it cannot) | fatrop (falls back to ipopt) | ipopt
    solver.update_iterations: 3      # (start-up) Newton steps per update at most (3: usually converged); 0 = converge each update
    solver.plan_check: rk4           # (start-up) open-loop check of full plans: rk4 (compiled fixed step, ~1 ms) | cvodes (variable step, ~30 ms more)
    solver.obstacle_free_twin: true  # (start-up) plans run on a twin NLP without obstacle slots while no sphere is known
    catch_mode: soft                 # (start-up) soft (move with the ball, then carry it to rest) | intercept (the paper's: position only)
    catch_speed_m_s: 0.2             # a soft catch's largest relative speed of end effector and ball (m/s)
    ball_mass_kg: 0.057              # (start-up) the ball carried to rest after a soft catch (a tennis ball)
    stop_time_s: 0.6                 # the stop after a soft catch (s)
    clearance_m: 0.02                # margin kept from every sphere (the CLI's and the map's default too)
    tf_min_s: 0.05
    tf_max_s: 2.0
    torque_limit_nm: 0.0             # 0 = no limit (as in the paper)
    velocity_limit_rad_s: 0.0        # joint-rate bound (rad/s), 0 = none
    gravity_m_s2: 9.81               # along -z of base_frame
    latency_margin_s: 0.02           # added to the expected solve time before a plan starts
    latency_budget_s: 0.0            # solve start to plan start (s); 0 = track recent solves
    max_latency_budget_s: 0.5        # bound of the tracked budget: it cannot latch up
    gate_m: 0.05                     # an estimate this near the ball's prediction refines it
    gate_sigmas: 3.0                 # ... widened by this many sigmas of pose.covariance
    outlier_window_s: 0.03           # estimates off the ball's track ignored this long (s); 0 = none
    fusion_window_s: 0.5             # fuse one ball's estimates this far back; 0 = plan each as sent
    joint_state_max_age_s: 0.05      # fresher joint_states correct a plan's start state
    hold_mode: feedback              # after the last planned command: feedback (gravity compensation + a PD around the final posture, on joint_states) | gravity | zero
    hold.kp_nm_rad: 40.0             # the feedback hold's stiffness (N m / rad)
    hold.kd_nm_s_rad: 10.0           # ... and damping (N m s / rad)
    braking.enabled: true            # intercept mode: plan a stop after the intercept (stock JTC accepts a trajectory ending at rest)
    braking.duration_s: 0.4          # intercept mode: its length (s)
    braking.segments: 20             # (start-up) segments of the stop NLP after a catch, soft or intercept
    # static_obstacles: [0.761, -1.058, -1.486, 0.4]   # flat [x, y, z, r, ...], none by default
    solution_library: package://dcnlp_planner/maps/cell_map.npz  # (start-up) map of `dcnlp map --segments 30 --max-obstacles 4` (a path or package://); "" = none
    library_start_tolerance: 0.01    # (start-up) the library applies to starts this near the map's (rad, rad/s)
    head_start: true                 # with a library: start a new ball's arm on the nearest mapped plan at once
    head_start_latency_s: 0.0        # from a new ball's estimate to its head start's first command (s); 0: 1.5 x what head starts take here, at least 20 ms
    record: false
    bag_dir: bags/recordings
    # QoS overrides (start-up), ROS 2's own parameters; e.g. for a tracker that publishes
    # with the sensor-data profile, and an obstacle publisher with the default profile:
    # qos_overrides:
    #   /target_release:
    #     subscription:
    #       reliability: best_effort
    #   /obstacles:
    #     subscription:
    #       durability: volatile
