"""The simulator's parameters, declared once (``srs config --section sim`` lists them).

Defaults model the paper's setup: a Pioneer P3-DX limited to 0.7 m/s, a Hokuyo UTM-30LX-like
laser, a partner driven at up to 1 m/s from a gamepad, no passers-by::

    from services.sim.params import SIM
    cfg = load_config(None, ["sim.walkers=8", "sim.speed=0"])   # 8 passers-by, lockstep
"""

from common.contract.config import Param, declare

SIM = declare("sim", [
    # --- world and time ---
    Param("world", "campus", "", None, "map: a built-in world name, a map_server .yaml or a vector .toml (--map overrides)"),
    Param("clutter", "none", "", ("none", "mapped", "all"),
          "the world's clutter (chairs, tables, benches, bins, bollards, trees): none; mapped (only the items on the "
          "served map); all (also the unmapped ones, seen by the laser and hit by bodies but not on the map)"),
    Param("physics_hz", 40.0, "Hz", (10.0, 1000.0), "physics rate; a whole multiple of laser_hz (truth and episode state are decimated to the nearest step)"),
    Param("speed", 1.0, "", (0.0, 1000.0), "sim seconds per wall second; 0 = lockstep, as fast as possible"),
    # --- robot (Pioneer P3-DX with a luggage carrier) ---
    Param("robot_max_v", 0.7, "m/s", (0.01, 5.0), "robot top forward/backward speed (the paper's limit)"),
    Param("robot_max_w", 1.75, "rad/s", (0.01, 10.0), "robot top turn rate"),
    Param("robot_max_acc", 1.0, "m/s²", (0.01, 20.0), "robot linear acceleration limit"),
    Param("robot_max_alpha", 3.0, "rad/s²", (0.01, 50.0), "robot angular acceleration limit"),
    Param("robot_radius", 0.30, "m", (0.05, 2.0), "radius of the robot's circular footprint"),
    Param("robots", 1, "", (1, 16), "robots in a setup with a robot: bus.robot_id, then r2, r3, ... (each its own keys)"),
    Param("people", 1, "", (1, 8), "people driven by a command in a setup with a partner: bus.human_id (the robots' "
          "partner), then h2, h3, ... (each its own command key; the others' search is not inferred by the robots)"),
    Param("robot_spacing", 1.0, "m", (0.2, 10.0), "the team's other robots start this far apart around the origin"),
    Param("watchdog", 0.5, "s", (0.05, 10.0), "without a command for this long, robot and partner decelerate to a stop"),
    Param("commander", "planner", "", None,
          "service whose liveliness token the simulator watches: when it vanishes (the process died) the robot brakes "
          "at once and its commands are ignored until the token is back ('' = watch nobody)"),
    Param("robot_brake_acc", 4.0, "m/s²", (0.01, 20.0),
          "emergency deceleration when the commander dies: 0.7 m/s to rest in 0.18 s, so the robot stands within 0.5 s "
          "of the planner's death even when noticing it takes 0.3 s"),
    Param("robot_brake_alpha", 10.0, "rad/s²", (0.01, 50.0), "emergency angular deceleration when the commander dies"),
    Param("bad_command_factor", 10.0, "", (1.0, 1000.0), "a command beyond this many times the limits is absurd: rejected"),
    # --- laser (Hokuyo UTM-30LX-like) ---
    Param("laser_fov_deg", 270.0, "deg", (1.0, 360.0), "laser field of view, centred on the robot heading"),
    Param("laser_beams", 1081, "", (2, 10000), "number of beams"),
    Param("laser_range_min", 0.1, "m", (0.0, 5.0), "closer returns read -inf (REP-117)"),
    Param("laser_range_max", 30.0, "m", (0.5, 200.0), "no return within this reads +inf (REP-117)"),
    Param("laser_hz", 40.0, "Hz", (1.0, 1000.0), "scan rate"),
    Param("laser_noise", 0.01, "m", (0.0, 1.0), "Gaussian range noise sigma (0 = exact ranges)"),
    # --- people ---
    Param("person_max_v", 1.0, "m/s", (0.05, 5.0), "partner top speed (holonomic, gamepad)"),
    Param("person_max_acc", 2.0, "m/s²", (0.05, 20.0), "partner acceleration limit"),
    Param("person_radius", 0.25, "m", (0.05, 1.0), "body radius of every person, for contact with walls, robot and each other"),
    Param("leg_radius", 0.06, "m", (0.01, 0.3), "radius of each leg circle the laser sees"),
    Param("leg_spacing", 0.22, "m", (0.0, 0.6), "distance between the legs, side by side, when standing"),
    Param("stride_amplitude", 0.35, "m", (0.0, 1.0), "fore-aft distance between the legs at full swing"),
    Param("step_length", 0.55, "m", (0.1, 2.0), "distance walked per step (half a gait cycle)"),
    Param("partner_offset", 1.0, "m", (0.0, 10.0), "the partner starts this far to the robot's left (right if blocked)"),
    Param("walkers", 0, "", (0, 200), "number of passers-by (the paper had none)"),
    Param("walker_speed", 1.1, "m/s", (0.1, 3.0), "preferred walking speed of passers-by"),
    Param("walker_speed_spread", 0.15, "m/s", (0.0, 1.0), "sigma of the per-walker preferred speed"),
    # --- episodes ---
    Param("mode", "task", "", ("task", "coverage"), "task: find a hidden object; coverage: search until coverage_target"),
    Param("setup", "collab_l3", "", ("robot_only", "person_only", "collab_l1", "collab_l2", "collab_l3"), "who takes part"),
    Param("origin", "A", "", None, "start origin label on the map (A, B, C)"),
    Param("seed", 0, "", (0, 2**31 - 1), "episode seed (object, walkers, noise)"),
    Param("timeout", 600.0, "s", (1.0, 86400.0), "episode time limit in sim seconds"),
    Param("coverage_target", 0.99, "", (0.01, 1.0), "coverage mode ends when the explored fraction reaches this"),
    Param("truth_hz", 10.0, "Hz", (0.1, 1000.0), "rate of the ground-truth message"),
    Param("episode_state_hz", 1.0, "Hz", (0.1, 100.0), "episode state is published on change and at this rate"),
    # --- crash recovery ---
    Param("recover", True, "", None,
          "under a launcher (SRS_LAUNCH_ID set) keep a checkpoint of the running episode, and resume from it after a crash"),
    Param("checkpoint_period", 0.25, "s", (0.02, 60.0), "wall seconds between checkpoints of a running episode (and at each phase change)"),
    Param("state_dir", "", "", None,
          "directory of the checkpoints <robot id>-<launch id>.npz; empty: $SRS_STATE_DIR/sim, else ~/.cache/srs-search/sim"),
])
