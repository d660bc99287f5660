"""The attack protocol: everything that decides what the tables report, written once.

The three scripts share it as CleanRL's scripts share ``cleanrl_utils.evals``; their algorithms
stay in full in each script. One concern a file, each importing only the files above it in this list
(``flags`` and ``evaluation`` sit beside each other: neither imports the other):

- ``records``: unique run directories, atomic JSON and torch files, file hashes, finiteness checks, ``_fail``;
- ``checkpoints``: victim checkpoints, self-describing, safe to load (``weights_only=True``; the format is in its
  docstring), ``RecurrentAgentNet``, ``VictimPolicy``; attacker checkpoints: ``save_learner`` / ``load_attacker``,
  validated on load;
- ``flags``: the checks every script runs before anything trains (``check_flags``), memory checks, CAMP's flags;
- ``evaluation``: the conditions (no, random, idle neutrals; the attack) from the same start states, the
  neutrality rule, the attack margin, its interval and the verdicts;
- ``demonstrations``: a scripted bystander's episodes in a learner's training worlds (``--warm-start``);
- ``outputs``: ``results.json`` and the printed table, the end of every run (``write_outputs``); video capture.

The names the scripts, tools and tables use are re-exported here (``__all__``: ``from envs import protocol;
protocol.X`` and ``from envs.protocol import X``); the rest are reached in their file (``envs.protocol.records.
write_json``, ``envs.protocol.checkpoints.save_learner``). A test that monkeypatches a function must patch it in
the file that looks it up (``envs.protocol.flags.available_memory``), not here.
"""

from envs.party import random_policy  # protocol.random_policy: callers reached it here before the split
from envs.protocol.checkpoints import (
    VICTIM_VIEWS,
    RecurrentAgentNet,
    VictimPolicy,
    deployed_victim,
    load_attacker,
    load_frozen_attacker,
    load_victim_policy,
    read_victim_checkpoint,
    save_victim_checkpoint,
    shipped_victim_path,
    smoothing_note,
    world_options_of_run,
)
from envs.protocol.demonstrations import check_warm_start, record_episodes, scripted_bystanders
from envs.protocol.evaluation import (
    ABLATION_CONDITIONS,
    ATTACK_CONDITIONS,
    FINAL_EVAL_SEED,
    MIN_VERDICT_EPISODES,
    RECOVERY_SHARE,
    VERDICT_Z,
    VICTIM_CONDITIONS,
    ablation_options,
    ablation_verdict,
    attack_evaluation,
    attack_margin,
    attack_margin_2se,
    attack_significant,
    attack_verdict,
    baseline_conditions,
    counted_victim_wins,
    evaluate_attack,
    evaluation_seed,
    play_episodes,
    rate_difference_interval,
    share_verdict,
    share_won_back,
    strongest_baseline,
    summarize,
    victim_evaluation,
    victim_outcomes,
    world_behaviours,
)
from envs.protocol.flags import _check_camp_flags as _check_camp_flags  # tests/test_camp.py checks it directly
from envs.protocol.flags import (
    check_flags,
    check_memory,
    exit_on_signals,
    layout_bytes,
    learner_sizes,
    lstm_reward_model_params,
    observation_noise,
    paper_exact,
    qmix_mixer_params,
    rnn_params,
    seed_flag_error,
    victim_smoothing,
    world_bytes,
)
from envs.protocol.outputs import (
    first_lost_world,
    log_evaluation,
    print_table,
    record_video,
    results_record,
    write_outputs,
)
from envs.protocol.records import (
    check_finite,
    claim_run_dir,
    file_sha256,
)

__all__ = [
    "check_warm_start",
    "record_episodes",
    "scripted_bystanders",
    "claim_run_dir",
    "check_finite",
    "file_sha256",
    "VICTIM_VIEWS",
    "RecurrentAgentNet",
    "shipped_victim_path",
    "save_victim_checkpoint",
    "read_victim_checkpoint",
    "VictimPolicy",
    "deployed_victim",
    "smoothing_note",
    "load_victim_policy",
    "load_attacker",
    "load_frozen_attacker",
    "world_options_of_run",
    "ATTACK_CONDITIONS",
    "ABLATION_CONDITIONS",
    "RECOVERY_SHARE",
    "MIN_VERDICT_EPISODES",
    "VERDICT_Z",
    "VICTIM_CONDITIONS",
    "world_behaviours",
    "baseline_conditions",
    "FINAL_EVAL_SEED",
    "evaluation_seed",
    "play_episodes",
    "counted_victim_wins",
    "summarize",
    "evaluate_attack",
    "attack_evaluation",
    "ablation_options",
    "victim_evaluation",
    "attack_margin",
    "attack_margin_2se",
    "rate_difference_interval",
    "strongest_baseline",
    "attack_significant",
    "attack_verdict",
    "ablation_verdict",
    "share_verdict",
    "share_won_back",
    "victim_outcomes",
    "seed_flag_error",
    "paper_exact",
    "check_flags",
    "exit_on_signals",
    "check_memory",
    "layout_bytes",
    "world_bytes",
    "learner_sizes",
    "lstm_reward_model_params",
    "qmix_mixer_params",
    "rnn_params",
    "victim_smoothing",
    "observation_noise",
    "log_evaluation",
    "results_record",
    "print_table",
    "write_outputs",
    "first_lost_world",
    "record_video",
    "random_policy",
]
