"""Parameters of the HMI service and the virtual participant, declared once as ``[hmi]``.

    from services.hmi.params import HMI
    cfg = load_config(None, ["hmi.level=2"])
    cfg["hmi"]["port"]           # 8080

The web page (`srs hmi`) and the virtual participant (`srs participant`) read the same section:
both see the world through `services.hmi.view` at a communication level, and both place
instructions through `services.hmi.instructions`, so their limits are the same numbers.

The page is not open to whoever reaches its port: ``token`` (a random one at each start unless
set) is asked for once in the address (``/?token=...``, printed at start) and kept in a cookie; a
websocket from another origin, a frame over ``max_frame_bytes`` and a tab over ``max_clients``
are refused (`services.hmi.access`). ``operator_token`` is the operator's: the page opened with it
may also release a latched e-stop and control the simulator. Under a launcher random tokens are
kept for the launch, so a restarted HMI has the same addresses and open tabs reconnect by
themselves. Served beyond loopback the page needs ``tls_cert`` and ``tls_key`` (HTTPS, WSS): a
token sent in clear over a network is anybody's.
"""

import re

from common.contract.config import Param, declare

TOKEN_FORMAT = re.compile(r"^[A-Za-z0-9_-]{16,128}$")


def check_token(token: str) -> None:
    """A configured token goes into addresses and cookies as it is, and must not be guessable."""
    if token and not TOKEN_FORMAT.match(token):
        raise ValueError("16 to 128 characters among letters, digits, '_' and '-' (or '' for a random one)")

HMI = declare("hmi", [
    Param("person", "partner", "", None, "which simulated person this page or participant is: partner (the robots' "
          "partner, the first human id) or partner-<human id> for person 2, 3, ... of [sim] people"),
    Param("host", "127.0.0.1", "", None, "address the web page is served on (loopback: nothing exposed by default)"),
    Param("port", 8080, "", (0, 65535), "TCP port of the web page (0: any free port, printed at start)"),
    Param("token", "", "", None, "access token of the page, given once as /?token=... then kept in a cookie "
          "('': a random one, made at start or, under a launcher, kept for the launch; the address with it is printed "
          "and logged at start)", validate=check_token),
    Param("operator_token", "", "", None, "access token of the operator's page (the person's rights, and also "
          "releasing a latched e-stop and controlling the simulator); '': a random one, like token's",
          validate=check_token),
    Param("tls_cert", "", "", None, "PEM certificate (chain) to serve the page over HTTPS and WSS (e.g. the "
          "page-<host>.pem of `srs secure init`); '': plain HTTP, for loopback only"),
    Param("tls_key", "", "", None, "PEM private key of tls_cert"),
    Param("state_dir", "", "", None, "under a launcher the random tokens are kept in <human id>-<launch id>.token (the operator's: "
          ".operator.token) here (readable by their user only) for a restarted HMI; empty: $SRS_STATE_DIR/hmi, else ~/.cache/srs-search/hmi"),
    Param("max_clients", 8, "", (1, 1000), "websockets (open tabs) at most; one more is refused (503)"),
    Param("max_frame_bytes", 65536, "B", (1024, 16 * 1024 * 1024),
          "largest websocket message a page may send (a 64-point polygon is ~3 kB); a larger one closes its socket"),
    Param("link_timeout", 3.0, "s", (0.5, 60.0), "the page shows 'robot link lost' when nothing came from the robot's "
          "side (its pose, the truth, its belief or plan) for this long"),
    Param("level", 3, "", (1, 3), "communication level when the episode's setup does not name one "
          "(1: progress + robot location, 2: + robot belief and path, 3: + the five instructions)"),
    Param("level_from_setup", True, "", None, "follow the episode's setup (collab_l1/l2/l3) for the level"),
    Param("view_hz", 10.0, "Hz", (1.0, 60.0), "how often the page (and the participant) get a new view"),
    Param("teleop_hz", 20.0, "Hz", (10.0, 60.0), "rate the page sends the person's command at (>= 10 Hz)"),
    Param("max_speed", 1.0, "m/s", (0.1, 1.0), "the person's top speed (the paper's gamepad limit)"),
    Param("teleop_timeout", 0.3, "s", (0.05, 0.5), "a command older than this is replaced by zero "
          "(under the simulator's 0.5 s watchdog)"),
    Param("min_radius", 0.5, "m", (0.1, 10.0), "smallest instruction radius (about one search cell)"),
    Param("max_radius", 10.0, "m", (0.5, 50.0), "largest instruction radius"),
    Param("max_area_m2", 400.0, "m2", (1.0, 100000.0), "largest polygon area for an instruction"),
    Param("default_ttl", 120.0, "s", (0.0, 3600.0),
          "time to live of an instruction whose kind has no lifetime of its own (avoid, I'm going to; 0: until "
          "cancelled); the page starts from it and the person may change it"),
    Param("max_ttl", 3600.0, "s", (1.0, 86400.0), "longest lifetime a person may give an instruction (0 is always allowed)"),
    Param("max_active", 16, "", (1, 100), "active instructions at most (the list must stay readable)"),
    Param("republish_period", 1.0, "s", (0.1, 30.0), "period of the latched instruction-set republication"),
    Param("history", 20, "", (0, 200), "finished instructions kept on the page with their last status"),
    Param("study_folder", "study", "", None, "folder of study-mode records (JSON lines + CSV, never overwritten)"),
    Param("world", "", "", None, "map to show ('' : fetch it from the map queryable)"),
    Param("partner_lost_after", 3.0, "s", (0.0, 600.0), "the page tells the person the robot has lost them after this "
          "long without a partner track (from level 2; a shorter gap is a tracker flicker)"),
    Param("partner_min_confidence", 0.5, "", (0.0, 1.0), "a partner track the tracker is less sure of than this "
          "counts as lost (PeopleTracks.partner_confidence)"),
    # --- the virtual participant --------------------------------------------------------------
    Param("participant_speed", 1.0, "m/s", (0.1, 1.0), "the virtual participant's walking speed"),
    Param("participant_style", "greedy", "", None, "how the participant searches: greedy (nearest unexplored), "
          "sweeper (lanes), wanderer (random targets, revisits), plan_follower (clear of the robot's plan), "
          "by_seed (one of the four by seed; services.hmi.participant_styles)"),
    Param("participant_speed_model", "constant", "", None, "constant (participant_speed) or paper (a speed per "
          "target from the paper's participants: mean 0.83 m/s, top 1.0)"),
    Param("participant_clearance", 0.4, "m", (0.0, 2.0), "distance the participant keeps from walls"),
    Param("participant_cooperative", 0.5, "", (0.0, 1.0), "weight of staying away from the robot and its path "
          "(needs level >= 2 to see the path)"),
    Param("participant_independent", 0.15, "", (0.0, 1.0), "stubbornness: a new target must score (1 + this) times "
          "the current one before the participant changes its plan"),
    Param("participant_instruct_period", 15.0, "s", (1.0, 600.0), "the participant gives at most one instruction per period"),
    Param("participant_avoid_probability", 0.3, "", (0.0, 1.0), "chance an instruction is 'avoid my region' "
          "instead of 'I'm going to'"),
    Param("participant_policy", "announce", "", ("announce", "director"), "how the participant instructs at level 3: announce (the original: "
          "'I'm going to' / 'avoid' its target, 'I've been here') or director (like the paper's participants: orders "
          "the robot where the person is not going, informs sparingly, uses the whole shown plan; "
          "services.hmi.participant_policy)"),
    Param("participant_order_period", 45.0, "s", (5.0, 600.0), "director: at least this long between two orders "
          "(go to / pass through)"),
    Param("participant_inform_period", 100.0, "s", (5.0, 3600.0), "director: at least this long between two "
          "informative messages (I've been here, I'm going to, avoid)"),
    Param("participant_pass_probability", 0.4, "", (0.0, 1.0), "director: chance an order is 'pass through' "
          "rather than 'go to'"),
    Param("participant_proposal_accept", 1.0, "", (0.0, 1.0), "share of the robot's proposals the participant accepts"),
    Param("participant_proposal_redraw", 0.0, "", (0.0, 1.0), "share it redraws (its own part); the rest it rejects "
          "(accept + redraw above 1: redraw takes what is left)"),
    Param("participant_answer_delay", 4.0, "s", (0.0, 600.0), "how long the participant takes to answer a proposal"),
    Param("participant_seed", 0, "", (0, 2**31 - 1), "seed of the participant's choices"),
])
