"""The explorer's parameters, declared once (section ``[explorer]``; see `common.contract.config`).

Detection radii and the cell size are not here: the search grid is shared, so they live in the
``[search]`` section (`common.contract.params`) and every service counts the same cells.

    srs config --section explorer
    srs explorer --map campus --set explorer.w_i=0.3
"""

from common.contract.config import Param, declare

EXPLORER = declare("explorer", [
    Param("w_o", 0.8, "", (0.0, 1.0), "weight of the normalised observability O in the search score S (paper's best)"),
    Param("w_i", 0.2, "", (0.0, 1.0), "weight of the normalised isolation I in the search score S (paper's best)"),
    Param("partner_inference", True, "", None,
          "infer what the partner searched from its track (false, an ablation: the explorer does not listen to the tracks)"),
    Param("partner_seen_window", 0.2, "s", (0.0, 5.0),
          "the partner counts as seen if its track was updated by a detection this recently (coasting does not count)"),
    Param("theory_of_mind", False, "", None,
          "predict what the person searched while out of sight (services.explorer.partner_belief) and weigh the "
          "reward by it (false: the paper's seen-only belief)"),
    Param("tom_particles", 48, "", (1, 1024), "hypotheses of the person's walk"),
    Param("tom_hz", 2.0, "Hz", (0.1, 20.0), "rate the hypotheses are walked forward at"),
    Param("tom_walking_speed", 0.83, "m/s", (0.1, 2.0), "the person's speed before it is measured (the paper's mean)"),
    Param("tom_max_speed", 1.0, "m/s", (0.1, 3.0), "the fastest a hypothesis walks (the paper's top speed)"),
    Param("tom_horizon", 120.0, "s", (1.0, 3600.0), "tau: a sighting predicted a s after the last real one counts exp(-a/tau)"),
    Param("tom_w_gain", 3.0, "", (0.0, 100.0), "weight of the unsearched cells a step shows, per mean obs size"),
    Param("tom_w_heading", 2.0, "", (0.0, 100.0), "weight of keeping one's heading"),
    Param("tom_w_frontier", 1.0, "", (0.0, 100.0), "weight of walking towards the nearest unsearched cell"),
    Param("tom_w_goal", 2.0, "", (0.0, 100.0), "weight of walking towards an 'I'm going to' place"),
    Param("tom_noise", 0.5, "", (0.0, 100.0), "scale of the Gumbel noise of each step's choice (the model's doubt)"),
    Param("tom_seen_sigma", 2.0, "m", (0.1, 50.0), "spread of a sighting's likelihood when the person reappears"),
    Param("tom_miss_probability", 0.2, "", (0.001, 1.0), "chance the tracker misses the person in the robot's view"),
    Param("tom_clearance", 0.3, "m", (0.0, 2.0), "cells closer to a wall than this are not walked"),
    Param("tom_frontier_period", 10.0, "s", (0.5, 600.0), "period of the walking-distance field to unsearched cells"),
    Param("tom_seed", 0, "", (0, 2**31 - 1), "seed of the hypotheses' choices"),
    Param("team", True, "", None,
          "share the robot's own observations on explorer_observed and merge the other robots' (services.explorer.team); "
          "false: an ablation, each robot of a team searches alone"),
    Param("publish_hz", 1.0, "Hz", (1.0, 50.0), "heartbeat rate of the map and reward messages (they also go out on change)"),
    Param("max_publish_hz", 10.0, "Hz", (1.0, 100.0), "ceiling on change-driven publications (a fast pose stream is coalesced)"),
    Param("persist", True, "", None, "keep the belief on disk so a crashed explorer restarts with it"),
    Param("state_dir", "", "", None,
          "directory of the state files <robot id>-<grid hash>.npz (one per world); empty: $SRS_STATE_DIR/explorer, "
          "else ~/.cache/srs-search/explorer"),
    Param("instruction_min_radius", 0.5, "m", (0.0, 100.0), "smallest circle radius accepted for 'going to' / 'been here'"),
    Param("instruction_max_radius", 30.0, "m", (0.1, 1000.0), "largest circle radius accepted for 'going to' / 'been here'"),
])
