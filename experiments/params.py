"""The experiment runner's parameters, declared once as ``[experiment]`` (`srs config --section experiment`).

The command line's options (--world, --setups, --origins, --episodes, --seed, --timeout, --jobs, --cluster)
override these; everything else about an episode comes from the services' own sections, so
``--set planner.nodes=5000`` or ``--set explorer.w_i=0`` change an experiment the same way they
change a live run::

    from experiments.params import EXPERIMENT
    cfg = load_config(None, ["experiment.episodes=10"])["experiment"]
"""

from common.contract.config import Param, declare

EXPERIMENT = declare("experiment", [
    Param("world", "campus", "", None, "map: a built-in world name, a map_server .yaml or a vector .toml"),
    Param("setups", "robot_only,person_only,collab_l1,collab_l2,collab_l3", "", None,
          "comma-separated setup names (see `srs experiment --list-setups`): the paper's five, the baselines "
          "frontier and nbv, the ablations collab_l3_no_inference and robot_only_wi0, ..."),
    Param("origins", "A,B,C", "", None,
          "where episodes start: names of the map's origins (A,B,C; a map_server map's NAME.origins.toml) and/or "
          "poses NAME=x,y[,theta] separated by ';' (e.g. 'A=12,3;B=40,22,1.57'; experiments.origins)"),
    Param("episodes", 3, "", (1, 10000), "episodes per setup and origin (episode k uses seed + k)"),
    Param("seed", 0, "", (0, 2**31 - 1), "first episode seed (sim walkers and noise, planner, participant, object cell)"),
    Param("timeout", 900.0, "s", (1.0, 86400.0), "sim seconds after which an episode stops (coverage mode also stops at sim.coverage_target)"),
    Param("record_hz", 10.0, "Hz", (0.5, 100.0), "rate of the per-episode time series"),
    Param("activity_window", 2.0, "s", (0.1, 60.0),
          "an agent is active at t when it added new explored area during (t - window, t] (fluency metrics)"),
    Param("belief_period", 5.0, "s", (0.1, 600.0), "how often the belief of the person's search is scored "
          "against the truth (Brier; experiments.belief_score)"),
    Param("moving_speed", 0.05, "m/s", (0.0, 1.0), "an agent faster than this counts as moving (mean speed while moving)"),
    Param("jobs", 0, "", (0, 256), "parallel episodes (processes); 0 = os.cpu_count()"),
    Param("cluster", "", "", None,
          "address of a Dask scheduler (tcp://HOST:8786) whose workers run the episodes instead of local processes; "
          "empty: local (experiments.cluster; pip install 'srs-search[cluster]')"),
    Param("live_speed", 4.0, "", (0.1, 100.0), "--live: sim seconds per wall second of the simulator service"),
    Param("live_startup_timeout", 60.0, "s", (1.0, 600.0), "--live: wall seconds to wait for every service to be up"),
])
