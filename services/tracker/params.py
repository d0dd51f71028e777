"""The tracker's parameters, declared once (section ``[tracker]``; `srs config --section tracker`).

Detection thresholds were tuned on the real scans in ../shared/laser/leg_tracker_bsd (see
docs/tracker.md for the measured recall and precision); tracking and partner thresholds assume
walking people (≤ 1.5 m/s) seen at 10-40 Hz.

    from services.tracker.params import TRACKER
    cfg = load_config(None, ["tracker.leg_pair_distance=0.7"])["tracker"]
"""

from common.contract.config import Param, declare

TRACKER = declare("tracker", [
    # --- static background (needs the map and the robot pose) -------------------------------------
    Param("robot_mask_radius", 0.55, "m", (0.0, 5.0),
          "laser returns this close to another robot of the team (its published pose) are no returns: a robot is never a person"),
    Param("robot_mask_age", 1.0, "s", (0.0, 60.0), "another robot's pose older than this (at the scan's stamp) masks nothing"),
    Param("static_removal", True, "", None, "drop returns that lie on the map's blocked pixels (needs a map)"),
    Param("static_tolerance", 0.12, "m", (0.0, 1.0),
          "a return within this distance of a blocked map pixel is background (localisation + map error)"),
    # --- learned background (no map: offline bags, a laser without localisation) -------------------
    Param("learn_background", True, "", None,
          "without a map, learn static background from the scans: cells hit without a break for background_time"),
    Param("background_cell", 0.1, "m", (0.02, 1.0), "cell size of the learned background grid"),
    Param("background_extent", 80.0, "m", (5.0, 1000.0), "side of the learned background grid, centred on the first laser pose"),
    Param("background_time", 8.0, "s", (0.5, 600.0), "a cell hit without a break this long is background (people walk on)"),
    Param("background_gap", 1.0, "s", (0.05, 60.0), "a break in a cell's hits shorter than this (someone walking past) is ignored"),
    # --- segmentation: break between consecutive returns farther apart than base + per_m * range ---
    Param("jump_base", 0.06, "m", (0.0, 1.0), "jump distance at zero range"),
    Param("jump_per_m", 0.02, "m/m", (0.0, 0.5), "jump distance growth per metre of range (beam spread)"),
    Param("segment_min_points", 3, "", (1, 100), "a leg needs this many returns where it spans more beams ..."),
    Param("leg_min_beam_fraction", 0.4, "", (0.0, 1.0),
          "... and at least this share of the beams a leg spans at its range (far legs get 1-2 beams)"),
    Param("segment_max_points", 200, "", (2, 10000), "segments with more returns are background"),
    # --- leg classifier: the learned model, or the hand-tuned rules below ------------------------------
    Param("detector", "geometric", "", ("learned", "geometric"),
          "how segments are judged legs: the learned model (a random forest over segment shape features, trained on "
          "real scans and simulated clutter) or the hand-tuned geometric rules"),
    Param("leg_model", "", "", None, "the learned model's .npz (srs track train writes one); empty: the model shipped"),
    Param("leg_probability", 0.5, "", (0.0, 1.0), "learned: a segment is a leg when the model gives it at least this"),
    Param("learned_min_points", 2, "", (1, 100), "learned: segments with fewer returns have no shape to judge: never legs"),
    # --- geometric leg rules (hand-tuned on the real data) ----------------------------------------------
    Param("leg_min_width", 0.03, "m", (0.0, 1.0), "narrowest leg segment (first to last return)"),
    Param("leg_max_width", 0.40, "m", (0.05, 2.0), "widest leg segment (two legs side by side merge into one and still pass)"),
    Param("leg_max_range", 30.0, "m", (0.5, 100.0), "legs farther than this are not looked for"),
    Param("leg_min_curvature", 0.05, "", (0.0, 100.0),
          "min RMS residual to the best line, relative to that of a leg-radius arc of the same chord plus noise (0 = straight)"),
    Param("leg_max_radius", 0.30, "m", (0.02, 2.0), "largest fitted-circle radius of a leg (or of two legs together)"),
    Param("leg_max_occluded_edges", 1, "", (0, 2),
          "edges of a leg segment that may sit behind a nearer neighbour (0 = both edges in the clear)"),
    Param("leg_pair_distance", 0.8, "m", (0.1, 2.0), "two legs this close (centre to centre) are one person ..."),
    Param("leg_owner_radius", 0.35, "m", (0.0, 2.0),
          "... unless they lie within this of two different tracks' predictions (people side by side)"),
    # --- far people by motion against the map -------------------------------------------------------
    Param("far_by_motion", False, "", None,
          "with a map, beyond far_min_range every small blob of returns in mapped free space is a person candidate, "
          "confirmed only once its track has moved far_confirm_travel (clutter that stays put never does)"),
    Param("far_min_range", 9.0, "m", (1.0, 100.0),
          "beyond this a 0.12 m leg spans fewer than 3 beams of a 0.25° laser: legs cannot be told from posts by shape"),
    Param("far_max_width", 0.8, "m", (0.1, 3.0), "widest far blob (two legs at 30 m merge into one segment)"),
    Param("far_confirm_travel", 1.0, "m", (0.0, 20.0), "a track born from far blobs is confirmed once it has moved this far"),
    Param("far_lookback", 0.5, "s", (0.05, 5.0),
          "a far blob is a candidate only where the scans 1, 1.5, 2, 2.5 and 3 times this long ago saw through (it moved there)"),
    Param("far_free_margin", 0.3, "m", (0.0, 5.0), "... reaching at least this much beyond it (beam jitter, the body's depth)"),
    Param("far_confirm_time", 1.0, "s", (0.0, 60.0),
          "... and is this old (a track hopping between static blobs travels fast and briefly; people walk on)"),
    Param("far_max_misses", 6, "", (0, 100), "a tentative far track survives this many scans in a row without a blob (1-2 beams flicker)"),
    # --- tracking: constant-velocity Kalman filter in the map frame ---------------------------------
    Param("process_noise", 0.2, "m²/s³", (0.001, 100.0),
          "spectral density of a walking person's white-noise acceleration (velocity variance grows this much per second)"),
    Param("person_meas_sigma", 0.08, "m", (0.005, 1.0), "position noise of a paired-legs detection"),
    Param("leg_meas_sigma", 0.15, "m", (0.005, 1.0), "position noise of a single-leg detection (the other leg is hidden)"),
    Param("initial_speed_sigma", 1.0, "m/s", (0.01, 10.0), "velocity uncertainty of a new track"),
    Param("gate_chi2", 9.21, "", (1.0, 100.0), "Mahalanobis gate (chi-square, 2 dof; 9.21 = 99 %)"),
    Param("gate_max_distance", 1.0, "m", (0.1, 5.0), "never associate a detection farther than this from a track"),
    Param("max_speed", 2.5, "m/s", (0.1, 20.0), "velocities are clamped to this (people do not run past robots)"),
    Param("confirm_hits", 3, "", (1, 50), "N: detections needed to confirm a track ..."),
    Param("confirm_window", 5, "", (1, 100), "M: ... within this many of its latest scans"),
    Param("tentative_max_misses", 2, "", (0, 50), "a tentative track missed this many scans in a row is dropped"),
    Param("coast_time", 2.0, "s", (0.0, 60.0), "a confirmed track with no detection for this long is deleted"),
    Param("max_position_sigma", 1.5, "m", (0.1, 10.0), "a coasting track whose position sigma grows past this is deleted"),
    Param("unmapped_confirm_travel", 0.4, "m", (0.0, 10.0),
          "without a map (no static removal) a track is confirmed only once it has moved this far: background never walks"),
    Param("confirm_moves", 0, "", (0, 100),
          "a track is confirmed only once this many of its detections stood where the recent scans saw through (it "
          "moved there: far_lookback, far_free_margin; ego-motion undone by the poses), or, with a map, once "
          "confirm_hits of them were sure legs (static_confirm_probability): furniture never moves; 0: off"),
    Param("static_confirm_probability", 0.7, "", (0.0, 1.0),
          "with confirm_moves and a map, a track that has not moved is confirmed on confirm_hits detections whose leg "
          "probability reaches this (a person standing; the geometric rules' legs count as sure); never without a map"),
    Param("evidence_time", 3.0, "s", (0.1, 600.0),
          "with confirm_moves, a confirmed track none of whose detections moved or was a sure leg for this long is "
          "tentative again (left on clutter by a person walking past)"),
    Param("merge_distance", 0.3, "m", (0.0, 2.0), "two tracks closer than this ..."),
    Param("merge_time", 0.5, "s", (0.0, 60.0), "... for this long are one person: the younger goes (people keep ~0.5 m apart)"),
    Param("min_track_separation", 0.35, "m", (0.0, 2.0), "a new track is not started this close to an existing one"),
    # --- partner --------------------------------------------------------------------------------------
    Param("partner_search_radius", 2.0, "m", (0.2, 10.0), "at episode start the partner is the track within this of the robot the longest (nearness-weighted)"),
    Param("partner_search_time", 5.0, "s", (0.1, 120.0), "how long after the episode start the partner is chosen by that rule (then the choice stands)"),
    Param("partner_reacquire_time", 15.0, "s", (0.0, 600.0), "how long after losing the partner a new track may be adopted"),
    Param("partner_reacquire_radius", 1.0, "m", (0.1, 10.0), "a new track must appear this close to where the lost partner is predicted"),
    Param("partner_reacquire_speed", 0.5, "m/s", (0.0, 5.0), "the reacquire radius grows at this speed with the time since the loss"),
    Param("partner_reacquire_max_radius", 3.0, "m", (0.1, 20.0), "the reacquire radius never exceeds this"),
    Param("partner_reacquire", "nearby", "", ("nearby", "reachable"),
          "how a lost partner is found again: nearby (the rule above: within partner_reacquire_time and a few metres) "
          "or reachable (after any time, anywhere the partner could have walked to on the map, the likeliest candidate)"),
    Param("partner_top_speed", 1.8, "m/s", (0.3, 10.0), "reachable: the partner walks at most this fast along the map ..."),
    Param("partner_reach_slack", 1.0, "m", (0.0, 20.0), "... plus this (where they were lost, where the new track starts)"),
    Param("partner_reach_cell", 0.25, "m", (0.05, 2.0), "reachable: cell of the geodesic distance graph (doorways need ~2 cells)"),
    Param("partner_pace_sigma", 0.25, "m/s", (0.01, 5.0),
          "reachable: a candidate walking this much faster or slower than the partner walked is exp(-1/2) as likely"),
    Param("partner_pace_time", 3.0, "s", (0.1, 120.0), "reachable: walking time after which a pace is judged in full"),
    Param("partner_adopt_confidence", 0.5, "", (0.0, 1.0),
          "reachable: a candidate is taken for the partner once its share of the likelihood reaches this ..."),
    Param("partner_stranger_weight", 0.5, "", (0.0, 100.0),
          "... each other newcomer since the loss (gone, or out of reach) weighing this much against it"),
    Param("partner_review_time", 30.0, "s", (0.0, 3600.0),
          "reachable: for this long after a re-identification the choice is reviewed against the other candidates"),
    Param("partner_switch_ratio", 4.0, "", (1.0, 1e6), "... another candidate this many times likelier takes over ..."),
    Param("partner_reject_likelihood", 0.05, "", (0.0, 1.0), "... and a choice whose likelihood falls below this is undone"),
    Param("partner_prediction_horizon", 1.0, "s", (0.0, 10.0), "the lost partner's last velocity is extrapolated at most this long"),
])
