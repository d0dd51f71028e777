"""The planner's parameters, declared once (OMPL-style: name, default, unit, range, description).

Every number the planner uses lives here, so ``srs config --show --section planner`` documents the
whole service and ``--set planner.nodes=5000`` tunes it::

    from common.contract.config import load_config
    import services.planner.params  # declares [planner]
    cfg = load_config(None, ["planner.nodes=5000"])["planner"]

Scale (DESIGN.md §2.3): costs are in metres of travel. ``c_conn`` is the segment length, a
cumulative density ``s`` adds ``s`` metres per metre driven, a consumable or final amplitude is
worth that many metres of detour. The search reward R lies in [0, log 2], so ``w_R = 50`` makes the
best cell worth ~35 m of travel, and a go-to (500) beats any search reward.
"""

from common.contract.config import Param, declare

PLANNER = declare("planner", [
    # --- S-RRT* growth ------------------------------------------------------------------------
    Param("nodes", 2000, "", (10, 200000), "node budget per plan (tree size, all trees together)"),
    Param("time_budget", 0.15, "s", (0.001, 60.0), "wall-time budget per plan (ignored in lockstep runs: only the node budget counts)"),
    Param("steer_step", 2.0, "m", (0.05, 20.0), "longest new edge: samples further than this from the tree are pulled in"),
    Param("neighbour_radius", 4.0, "m", (0.1, 50.0), "largest choose-parent / rewire radius (the shrinking radius never exceeds it)"),
    Param("rewire_factor", 1.1, "", (0.1, 10.0), "multiplies the RRT* optimal radius gamma* = 2 sqrt(1.5 A_free / pi) (OMPL's default 1.1)"),
    Param("max_neighbours", 40, "", (1, 1000), "at most this many nearest neighbours are considered for choose-parent and rewire"),
    Param("seed", 0, "", (0, 2**31 - 1), "random seed; plan k uses seed + k so runs repeat exactly"),
    Param("guide_fraction", 0.5, "", (0.0, 1.0),
          "share of the samples drawn near the routes to the go-to roots, after the routes' waypoints (the rest uniform "
          "over the free space; 0: all uniform, no waypoints)"),
    Param("guide_cell", 0.3, "m", (0.05, 2.0), "cell of the coarse free space the routes to the go-to roots are found on"),
    Param("guide_spread", 1.0, "m", (0.05, 20.0),
          "largest standard deviation of a guided sample around its route point (less where the route is narrow: its clearance "
          "beyond the robot's)"),
    Param("plan_slice", 0.005, "s", (0.0, 1.0),
          "a plan grows in slices of this much wall time, with the messages that arrived meanwhile handled between them "
          "(bounds the stop latency; 0: each plan at once; lockstep runs always plan at once)"),
    Param("sample_chunk", 256, "", (1, 100000), "samples drawn per call of the growth kernel (the time budget is checked between calls)"),
    # --- geometry -------------------------------------------------------------------------------
    Param("robot_radius", 0.30, "m", (0.05, 2.0), "robot footprint radius (Pioneer P3-DX with luggage carrier)"),
    Param("clearance_margin", 0.10, "m", (0.0, 2.0), "extra clearance for tree nodes and edges on top of the robot radius (0.1: a 0.6 m robot passes 1.0 m doors)"),
    # --- cost scale (DESIGN.md §2.3) ------------------------------------------------------------
    Param("w_R", 50.0, "m", (0.0, 10000.0), "weight of the search reward: metres of travel worth one unit of R"),
    Param("min_edge_factor", 0.05, "", (0.0, 1.0), "cumulative densities are clamped so that an edge costs at least this times its length (>= 0 keeps RRT* sound)"),
    Param("selection_min_distance", 1.0, "m", (0.0, 20.0), "end nodes closer than this to the robot are not selected"),
    Param("selection_hysteresis", 0.10, "", (0.0, 1.0), "keep the current target unless a new end node lowers C_sel by at least this fraction"),
    Param("target_keep_radius", 1.0, "m", (0.05, 10.0), "a node within this of the previous target counts as the current target"),
    # --- the source set ---------------------------------------------------------------------------
    Param("go_to_amplitude", 500.0, "m", (1.0, 1e6), "go-to reward (final, attractive): must exceed w_R * log 2 and the travel to the target"),
    Param("go_to_r0", 5.0, "m", (0.1, 1000.0),
          "go-to reward fall-off outside its place, A / (1 + d / r0): its slope beats travel out to ~9 r0, and a node d = 2 m "
          "away behind a wall loses A d / (r0 + d) = 143 m of reward (a detour shorter than that reaches the place)"),
    Param("go_to_dwell", 2.0, "s", (0.0, 60.0), "a go-to completes once the robot stayed inside its place this long"),
    Param("pass_through_amplitude", 20.0, "m", (0.0, 1e5), "pass-through reward (consumable, attractive): the detour it is worth"),
    Param("avoid_amplitude", 5.0, "", (0.0, 1e4), "avoid density (cumulative, repulsive): extra metres of cost per metre driven inside"),
    # --- teams (services.planner.team): the other robots' current paths repel, so robots spread out ---
    Param("team_paths", True, "", None, "the other robots' paths (planner_path of each robot) become repulsive sources"),
    Param("team_goal_amplitude", 20.0, "m", (0.0, 1e4),
          "cost of ending where another robot is heading (final, repulsive Gaussian at its path's end)"),
    Param("team_goal_sigma", 5.0, "m", (0.1, 100.0), "width of that Gaussian (about a detection radius: the views overlap)"),
    Param("team_path_amplitude", 10.0, "m", (0.0, 1e4),
          "cost of ending on another robot's way (final, repulsive, Gaussian of the distance to its path)"),
    Param("team_path_sigma", 4.0, "m", (0.1, 100.0), "width of the corridor around another robot's path"),
    Param("team_path_ttl", 10.0, "s", (0.5, 3600.0), "another robot's path repels this long after its stamp (a robot gone stops repelling)"),
    Param("personal_space_amplitude", 3.0, "", (0.0, 1e4), "personal-space density at a person (cumulative, repulsive Gaussian)"),
    Param("personal_space_sigma", 0.8, "m", (0.05, 10.0), "personal-space Gaussian width (proxemics: personal zone ~0.5-1.2 m)"),
    Param("obstacle_amplitude", 1.0, "", (0.0, 1e4), "obstacle-proximity density at the clearance limit (cumulative, repulsive)"),
    Param("obstacle_r0", 0.5, "m", (0.01, 100.0), "obstacle-proximity power-decay length: A (1 + d / r0)^-k, d = clearance beyond the limit"),
    Param("obstacle_k", 2.0, "", (0.1, 10.0), "obstacle-proximity power-decay exponent"),
    Param("obstacle_reach", 3.0, "m", (0.0, 100.0), "obstacle proximity is zero beyond this distance past the clearance limit"),
    # --- execution --------------------------------------------------------------------------------
    Param("replan_hz", 1.0, "Hz", (1.0, 50.0), "replanning rate (also replans when the sources change)"),
    Param("min_replan_interval", 0.5, "s", (0.0, 10.0),
          "a change of the sources replans at most this often (tracks appearing and leaving would replan every scan)"),
    Param("control_hz", 10.0, "Hz", (10.0, 200.0), "cmd_vel rate"),
    Param("lookahead", 0.8, "m", (0.1, 10.0), "pure-pursuit lookahead distance"),
    Param("max_v", 0.7, "m/s", (0.0, 3.0), "forward speed limit (the paper's Pioneer with a luggage carrier)"),
    Param("max_w", 1.75, "rad/s", (0.0, 10.0), "turn-rate limit (Pioneer P3-DX)"),
    Param("max_accel", 0.6, "m/s^2", (0.01, 10.0), "forward acceleration limit (also used to brake towards the path's end)"),
    Param("max_alpha", 3.0, "rad/s^2", (0.01, 50.0), "turn-rate acceleration limit"),
    Param("turn_in_place_angle", 1.0, "rad", (0.1, 3.1416), "heading error above which the robot turns on the spot"),
    Param("safety_distance", 0.20, "m", (0.0, 5.0), "stop if the laser sees an obstacle this close to the robot's front (inside its width)"),
    Param("laser_obstacles", False, "", None,
          "plan around what the laser sees and the map does not (unmapped clutter, moved furniture); off by default "
          "this round (it changes the plans), to be turned on with sim.clutter = \"all\""),
    Param("laser_obstacle_range", 8.0, "m", (0.5, 100.0), "laser obstacles: returns farther from the robot are not kept"),
    Param("laser_obstacle_memory", 3.0, "s", (0.0, 600.0), "laser obstacles: a scan's returns are remembered this long"),
    Param("laser_obstacle_tolerance", 0.15, "m", (0.0, 2.0),
          "laser obstacles: a return this close to a blocked map pixel is the map itself (localisation error)"),
    Param("people_slow_distance", 2.0, "m", (0.0, 20.0), "start slowing down when a person is this close"),
    Param("people_stop_distance", 0.7, "m", (0.0, 10.0), "stop moving towards a person this close (never drive into the partner)"),
    Param("stale_limit", 0.2, "s", (0.01, 10.0), "stop when the latest pose or scan is older than this"),
    Param("goal_tolerance", 0.3, "m", (0.01, 5.0), "the path's end counts as reached within this distance"),
    # --- recovery when stuck (services/planner/recovery.py; the baselines too) -----------------------
    Param("stuck_time", 6.0, "s", (0.5, 600.0),
          "no progress this long while the robot has a plan and may move starts a recovery (turning on the spot to face a path "
          "takes ~2 s)"),
    Param("stuck_progress", 0.2, "m", (0.01, 10.0), "progress: the path left to the target got this much shorter"),
    Param("recovery_time", 1.5, "s", (0.1, 30.0), "how long the robot backs off (or turns on the spot) before replanning"),
    Param("recovery_speed", 0.15, "m/s", (0.01, 1.0), "backing-off speed (only with room behind: safety_distance + the distance backed off)"),
    Param("recovery_turn_rate", 0.8, "rad/s", (0.05, 10.0), "turn rate on the spot when there is no room behind (at most max_w)"),
    Param("unreachable_time", 30.0, "s", (0.0, 3600.0), "a target the robot got stuck on is not selected again for this long"),
    Param("unreachable_radius", 1.0, "m", (0.05, 50.0), "end nodes within this of a target marked unreachable are not selected"),
    # --- proposals and agreement (level 3, services/planner/agreement.py; beyond the paper) ----------
    Param("proposals", False, "", None, "propose a split of the remaining area to the person (level 3); an accepted one "
          "keeps the robot out of the person's part (off by default: the paper's robot proposes nothing)"),
    Param("proposal_first", 20.0, "s", (0.0, 3600.0), "no proposal before this much of the episode has passed"),
    Param("proposal_ttl", 30.0, "s", (1.0, 3600.0), "an unanswered proposal expires after this long"),
    Param("proposal_cooldown", 60.0, "s", (0.0, 3600.0), "after a rejection or an expiry, the next proposal waits this long"),
    Param("proposal_renew_share", 0.15, "", (0.0, 1.0), "an agreement ends (and what remains is split again) when either "
          "part has less than this share of the unexplored cells it had"),
    Param("proposal_hold", 150.0, "s", (0.0, 86400.0), "an agreement ends after this long at most and what remains is "
          "split again (the robot's belief of the person's part is stale; 0: no limit)"),
    Param("proposal_min_cells", 200, "", (1, 10**7), "no proposal when fewer unexplored reachable cells remain (each part "
          "needs a quarter of this)"),
    Param("proposal_balance", 0.1, "", (0.0, 1.0), "the robot's share of the remaining cells may differ from its share "
          "of the two speeds by at most this (1: the split follows who reaches each cell first, however uneven)"),
    Param("proposal_person_speed", 0.85, "m/s", (0.1, 3.0), "the person's speed the geodesic split assumes"),
    Param("agreement_amplitude", 3.0, "", (0.0, 1e4), "density of the repulsive source over the person's agreed part "
          "(extra metres of cost per metre driven inside)"),
    Param("tree_view_nodes", 1500, "", (0, 100000), "at most this many tree nodes are published for viewing (decimated)"),
])
