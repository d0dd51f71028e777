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
    Param("publish_hz", 1.0, "Hz", (1.0, 50.0), "heartbeat rate of the map and reward messages (they also go out on change)"),
    Param("max_publish_hz", 10.0, "Hz", (1.0, 100.0), "ceiling on change-driven publications (a fast pose stream is coalesced)"),
    Param("persist", True, "", None, "keep the belief on disk so a crashed explorer restarts with it"),
    Param("state_dir", "", "", None,
          "directory of the state files <robot id>-<grid hash>.npz (one per world); empty: $SRS_STATE_DIR/explorer, "
          "else ~/.cache/srs-search/explorer"),
    Param("instruction_min_radius", 0.5, "m", (0.0, 100.0), "smallest circle radius accepted for 'going to' / 'been here'"),
    Param("instruction_max_radius", 30.0, "m", (0.1, 1000.0), "largest circle radius accepted for 'going to' / 'been here'"),
])
