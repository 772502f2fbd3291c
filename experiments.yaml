# Every experiment of "Is High Variance Unavoidable in RL? A Case Study in Continuous Control"
# (Bjorck, Gomes, Weinberger; ICLR 2022), by name, plus two small studies that run on a laptop CPU.
#
#   varstudy validate experiments.yaml
#   varstudy expand experiments.yaml --study ideas            # dry run: runs, frames, compute
#   varstudy submit experiments.yaml --study ideas            # queue it
#   varstudy submit experiments.yaml --study main --seeds 3 --obs states --set budget.frames=20000
#
# A run is identified by a hash of its resolved config (agent after overrides, task, seed streams,
# budget), so runs shared between studies are trained once. The paper reuses its baseline runs across
# tables and figures; here the same holds by construction: baseline seed s of task t is one run,
# whichever study names it.
#
# Seed numbering (chosen so that the paper's shared runs hash equal and its independent ones do not):
#   0..39    the shared pool: baseline runs (verify, main, ideas, features, lr, eval-variance,
#            random-action sources, the first run of each reseed pair) and main's combined runs;
#            10-seed studies use 0..9, i.e. the first 10 of main's 40.
#   100..109 critic-norm ("using 10 new seeds", appendix "Normalization for the critic")
#   200..209 sparse and critic-ablation (their tables share the "baseline" = combined row and the
#            ac = avg critic row, so these two studies share those runs)
#   300..309 the second run of each reseed pair
# combined++ in more-tasks uses 0..9, independent of the sparse ablation it was chosen on (200..209),
# as the paper says ("seeds are independent from experiments in [the sparse appendix]").

version: 1

defaults:
  agent: {}  # AgentConfig's defaults ARE the paper's appendix table (DrQ-v2 medium): lr 1e-4,
             # tau 0.01, update every 2 steps, stddev linear(1.0,0.1,500000), clip 0.3,
             # 4000 seed frames, batch 256, 3-step returns, discount 0.99
  env:
    obs: pixels  # 84x84 RGB, 3 stacked frames
    image_size: 84
    frame_stack: 3
    action_repeat: 2
  budget:
    frames: 1_000_000  # = 1000 episodes of 1000 frames
    eval_every_frames: 10_000
    eval_episodes: 10
  run:  # how the worker runs a job; not part of a run's identity
    trace_every_updates: 100
    checkpoint_frames: [500_000]  # episode 500 of every run: the pretrain methods' encoder source
    resumable_every_frames: 100_000

methods:
  # --- the baseline: DrQ-v2 with the medium hyperparameters ---
  baseline: {}
  sb3_sac:
    agent: "agents.sb3:sac"  # Stable-Baselines3's SAC (agents/sb3.py; the `sb3` extra), SB3's defaults
    label: SB3 SAC
    doc: SB3's SAC from states, with DrQ-v2's 2,000 agent steps of random actions and a 100k buffer
    learning_starts: 2000
    buffer_size: 100_000

  # --- "Improving stability" (table: stability ideas) ---
  penalty:
    # lambda times the mean over batch and action dimensions of a_pre^2 (a_pre: the actor's pre-tanh
    # mean, after output norm when that is on), added to the actor loss; the paper writes
    # lambda * ||a_pre||^2; lambda tuned on hopper (appendix)
    action_penalty: 1.0e-6
  actor_pnorm:
    label: actor pnorm
    normalization: actor_pnorm
  both_pnorm:
    label: both pnorm
    normalization: both_pnorm
  layer_norm:
    label: layer norm
    normalization: layer_norm
  lr_warmup:
    label: lr warmup
    lr_warmup_steps: 10_000  # "linearly increasing the learning rate from zero over the first 10,000 steps" (agent steps)
  grad_clip_1:
    label: grad clip 1
    grad_clip_norm: 1.0
  grad_clip_10:
    label: grad clip 10
    grad_clip_norm: 10.0
  spectral:
    normalization: spectral
  scale_down:
    label: scale down
    final_layer_scale: 0.01  # final layers of actor and critic downscaled by 100 at init
  output_norm:
    label: output norm
    normalization: output_norm

  # --- "Is feature learning to blame?" (table: self-supervised and pretrained encoders) ---
  self_supervised_10k:
    label: self-supervised 10k
    ssl_steps: 10_000
  self_supervised_20k:
    label: self-supervised 20k
    ssl_steps: 20_000
  pretrain:
    doc: conv encoder from a better-than-average baseline run of the same task at episode 500
    encoder_init: pretrained
  pretrain_small_lr:
    label: pretrain + small lr
    extends: pretrain
    pretrained_encoder_lr_scale: 0.1

  # --- "Combining fixes" ---
  combined:
    doc: both pnorm + penalty + self-supervised learning for the first 10,000 steps
    normalization: both_pnorm
    action_penalty: 1.0e-6
    ssl_steps: 10_000
  combined_pp:
    label: combined++
    doc: combined + self-supervised learning for the whole run + asymmetrically clipped double Q
    extends: combined
    ssl_steps: all
    critic_target_q: avg  # avg(Q1, Q2) in the critic's target ...
    actor_q: min          # ... min(Q1, Q2) kept in the actor loss

  # --- critic-loss ablation (appendix table "various types of clipped double q-learning") ---
  # Our reading: this table's "baseline" row is the combined agent, not DrQ-v2. Its numbers
  # (641.8, 596.5, 648.0, 872.6) are exactly the sparse-ablation table's "baseline" row, and its
  # "avg critic" row (761.5, 811.3, 639.0, 939.2) is exactly that table's "ac" row, whose fixes are
  # added to combined. So avg actor / avg both / avg critic are combined + the change, and the
  # row "baseline" is the method `combined`. "Critic loss" = the target of eq. (1); "actor loss" =
  # the Q the actor maximises.
  avg_actor:
    label: avg actor
    extends: combined
    actor_q: avg
  avg_both:
    label: avg both
    extends: combined
    critic_target_q: avg
    actor_q: avg
  avg_critic:
    label: avg critic
    extends: combined
    critic_target_q: avg

  # --- sparse-task ablation (appendix table "three fixes for sparse tasks") ---
  # Each row adds fixes to combined (the row "baseline" is `combined`): ac = asymmetrically clipped
  # double Q, which is `avg_critic` above (the same runs: one method name, since the database keeps
  # one label per run), nz = no updates before the first non-zero reward, ssl = self-supervised
  # learning for the whole run. ssl+ac is what the paper then calls combined++.
  nz:
    doc: combined + no gradient updates before the first non-zero reward
    extends: combined
    wait_for_nonzero_reward: true
  ssl:
    doc: combined + self-supervised learning for the whole run
    extends: combined
    ssl_steps: all
  ssl_as_written:
    label: ssl as written
    doc: ssl with the paper's text instead of the authors' code (adjacent frames, BYOL's square loss)
    extends: ssl
    ssl_pair: adjacent
    ssl_objective: square
  ssl_ac:
    label: ssl+ac
    extends: avg_critic
    ssl_steps: all
  ssl_nz:
    label: ssl+nz
    extends: nz
    ssl_steps: all
  ac_nz:
    label: ac+nz
    extends: avg_critic
    wait_for_nonzero_reward: true
  ssl_nz_ac:
    label: ssl+nz+ac
    extends: ssl_ac
    wait_for_nonzero_reward: true

tasks:
  # the five tasks with the highest relative variance in DrQ-v2's results (appendix table)
  high_variance: [finger_turn_hard, walker_walk, hopper_hop, acrobot_swingup, reacher_hard]
  # the four sparse tasks of the sparse-task appendix
  sparse: [cartpole_swingup_sparse, finger_turn_hard, pendulum_swingup, reacher_hard]
  # the other 16 of the 21 easy and medium tasks (appendix table order)
  more16: [finger_turn_easy, walker_run, cup_catch, finger_spin, quadruped_run, quadruped_walk,
           cartpole_balance_sparse, reach_duplo, cartpole_swingup_sparse, cheetah_run, reacher_easy,
           pendulum_swingup, hopper_stand, cartpole_swingup, walker_stand, cartpole_balance]
  all21: [high_variance, more16]
  # table "learning rate 1e-3 on more tasks": the four high-variance tasks besides walker
  high_lr_four: [acrobot_swingup, finger_turn_hard, hopper_hop, reacher_hard]

studies:
  verify:
    doc: figure 1 (and its appendix companion) - the baseline over 40 seeds on the five tasks
    methods: [baseline]
    tasks: high_variance
    seeds: 40

  reseed:
    doc: >-
      figure 2 left and the correlation-over-time figure - ten init/seed-experience pairs per task,
      two runs each sharing init_seed and data_seed and differing in everything else (seed). The
      first run of pair k is verify's seed-k run (its streams all derive from k); the second has
      seed 300+k.
    methods: [baseline]
    tasks: high_variance
    seed_streams:
      - {init_seed: 0, data_seed: 0, seeds: [0, 300]}
      - {init_seed: 1, data_seed: 1, seeds: [1, 301]}
      - {init_seed: 2, data_seed: 2, seeds: [2, 302]}
      - {init_seed: 3, data_seed: 3, seeds: [3, 303]}
      - {init_seed: 4, data_seed: 4, seeds: [4, 304]}
      - {init_seed: 5, data_seed: 5, seeds: [5, 305]}
      - {init_seed: 6, data_seed: 6, seeds: [6, 306]}
      - {init_seed: 7, data_seed: 7, seeds: [7, 307]}
      - {init_seed: 8, data_seed: 8, seeds: [8, 308]}
      - {init_seed: 9, data_seed: 9, seeds: [9, 309]}

  random-action:
    doc: >-
      figure 2 right and its appendix figure - the final policies of ten baseline runs per task,
      each evaluated with every action replaced by a uniform random one with probability p
    kind: evaluate
    source: {study: verify, method: baseline, checkpoint: final}
    tasks: high_variance
    seeds: 10  # the source runs: verify's seeds 0..9
    sweep:
      random_action_prob: [0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0]

  features:
    doc: table "self-supervised learning or pretrained weights for the convolutional encoder", 10 seeds
    methods: [baseline, self_supervised_10k, self_supervised_20k, pretrain, pretrain_small_lr]
    tasks: high_variance
    seeds: 10
    # "For each task, we pick a run with above-average final performance and use its convolutional
    # weights at episode 500." The rule below picks, per task, verify's baseline run whose final return
    # is the smallest above the task's mean over verify's done runs (ties: the lowest seed). It is
    # applied when the pretrain runs are queued: `varstudy submit ... --study features` queues the
    # other methods at once and the pretrain runs once verify's runs (submitted with the same
    # --set/--seeds/--obs) are all finished; the chosen run is their dependency (run_dependencies) and
    # part of their ids, so submitting again gives the same runs. verify's runs save the episode-500
    # checkpoint this needs (at any --set budget.frames, since the checkpoint is a fraction).
    pretrained_encoder:
      study: verify
      method: baseline
      choose: smallest-above-mean
      checkpoint: fraction=0.5  # episode 500 = frame 500,000 at the paper's budget; scales with --set budget.frames

  ideas:
    doc: table "various stability improvements" - 11 methods x 5 tasks x 10 seeds
    methods: [baseline, penalty, actor_pnorm, both_pnorm, layer_norm, lr_warmup, grad_clip_1, grad_clip_10,
              spectral, scale_down, output_norm]
    tasks: high_variance
    seeds: 10

  main:
    doc: table "combining three improvements" - baseline vs combined over 40 seeds
    methods: [baseline, combined]
    tasks: high_variance
    seeds: 40

  more-tasks:
    doc: >-
      figure "performance for 21 tasks" and the performance profiles - baseline, combined and
      combined++ on all 21 tasks; "except for measurements in [the main table], we use 10 seeds":
      baseline and combined keep main's 40 seeds on the five original tasks
    blocks:
      - {methods: [baseline, combined], tasks: high_variance, seeds: 40}
      - {methods: [baseline, combined], tasks: more16, seeds: 10}
      - {methods: [combined_pp], tasks: all21, seeds: 10}

  sparse:
    doc: appendix table "three fixes for sparse tasks" - the fixes added to combined, 10 seeds
    # rows in the paper's order: baseline (= combined), ssl+ac, ssl+nz, ac+nz, nz, ac (= avg_critic), ssl, ssl+nz+ac
    methods: [combined, ssl_ac, ssl_nz, ac_nz, nz, avg_critic, ssl, ssl_nz_ac]
    tasks: sparse
    seeds: {start: 200, count: 10}

  critic-ablation:
    doc: appendix table "various types of clipped double q-learning" (row "baseline" = combined)
    methods: [combined, avg_actor, avg_both, avg_critic]
    tasks: sparse
    seeds: {start: 200, count: 10}  # the same runs as sparse's combined and ac (avg_critic) rows

  critic-norm:
    doc: appendix "Normalization for the critic" - Q-values and |dQ| traces on reacher hard, 10 new seeds
    methods: [baseline, actor_pnorm, both_pnorm]
    tasks: [reacher_hard]
    seeds: {start: 100, count: 10}
    run: {trace_every_updates: 10}  # denser traces for the early-training figures

  lr:
    doc: appendix table "changing learning rates" on walker - baseline and combined, 10 seeds
    methods: [baseline, combined]
    tasks: [walker_walk]
    seeds: 10
    sweep:
      agent.lr: [1.0e-4, 3.0e-4, 1.0e-3, 3.0e-3]

  high-lr:
    doc: appendix table "learning rate of 1e-3" - the four other high-variance tasks, 10 seeds
    methods: [baseline, combined]
    tasks: high_lr_four
    seeds: 10
    sweep:
      agent.lr: [1.0e-3]

  high-lr-cheetah-quadruped:
    doc: >-
      appendix figure "combined agents on two tasks when increasing the learning rate by a factor
      of 10" (cheetah run and quadruped walk, where the combined agents trail the baseline); we read
      "the combined agents" as combined and combined++. The default lr 1e-4 is in the sweep so the figure
      (learning-curves) compares against it: those runs are more-tasks' (the same ids), trained once.
    methods: [combined, combined_pp]
    tasks: [cheetah_run, quadruped_walk]
    seeds: 10
    sweep:
      agent.lr: [1.0e-4, 1.0e-3]

  tune-lambda:
    doc: >-
      appendix "Tuning lambda" - the action penalty lambda in {1e-1, 1e-2, 1e-3, 1e-4, 1e-5, 1e-6} on
      hopper hop, "for a short amount of time with five different seeds"; the baseline (lambda 0) at the
      same budget for the "improvement". Short = 100k frames (a tenth of a run) is our reading; the
      paper gives no number. Table: `varstudy report --study tune-lambda --table tune-lambda`.
    blocks:
      - {methods: [baseline], tasks: [hopper_hop], seeds: 5}
      - methods: [penalty]
        tasks: [hopper_hop]
        seeds: 5
        sweep:
          agent.action_penalty: [1.0e-1, 1.0e-2, 1.0e-3, 1.0e-4, 1.0e-5, 1.0e-6]
    budget: {frames: 100_000}

  eval-variance:
    doc: >-
      appendix table "sample variance and algorithm variance" - ten baseline runs x ten evaluation
      episodes per task (the per-episode returns of each run's final evaluation). These are verify's
      seeds 0..9, so nothing new is trained; the paper's 100-episode question is answered by its
      formula, not by more runs.
    methods: [baseline]
    tasks: high_variance
    seeds: 10

  # --- small studies for a CPU -------------------------------------------------------------------
  quick:
    doc: >-
      a few minutes on a 2-core laptop - baseline vs combined on walker from proprioceptive states,
      3 seeds, enough to print a table. Network and batch are shrunk (hidden 256, batch 128) and the
      exploration schedule is shortened to the budget so the agents learn something in 20k frames.
    methods: [baseline, combined]
    tasks: [walker_walk]
    seeds: 3
    env: {obs: states}
    agent:
      hidden_dim: 256
      batch_size: 128
      replay_capacity: 100_000
      stddev_schedule: linear(1.0,0.1,10000)
    budget: {frames: 20_000, eval_every_frames: 5_000, eval_episodes: 2}
    run: {trace_every_updates: 50, checkpoint_frames: [], resumable_every_frames: 10_000}

  smoke:
    doc: seconds, for tests - a tiny states-mode agent, 2 methods x 1 task x 2 seeds, two episodes each
    methods: [baseline, combined]
    tasks: [walker_walk]
    seeds: 2
    env: {obs: states}
    agent:
      hidden_dim: 32
      feature_dim: 16
      encoder_channels: 16
      ssl_head_dim: 32
      batch_size: 32
      replay_capacity: 2_000
      num_seed_frames: 1_000  # one episode of random experience (1000 frames = 500 agent steps)
      num_expl_steps: 500
    budget: {frames: 2_000, eval_every_frames: 1_000, eval_episodes: 1}
    run: {trace_every_updates: 10, checkpoint_frames: [], resumable_every_frames: 1_000}

  # --- reduced reproductions that run in the background on a CPU (docs/results/) -----------------
  lr-cpu:
    doc: >-
      the learning-rate table at CPU scale (docs/results/lr-cpu): walker walk from proprioceptive
      states, baseline vs combined at lr 1e-4 and 1e-3, 5 seeds, 30k frames (what fits in an hour
      of a 2-core CPU). The networks are narrowed (hidden 256) because updates at hidden 1024 would
      not fit that hour, and the exploration schedule is scaled to the budget as the paper's spans
      its whole run.
    methods: [baseline, combined]
    tasks: [walker_walk]
    seeds: 5
    env: {obs: states}
    agent:
      hidden_dim: 256
      replay_capacity: 100_000
      stddev_schedule: linear(1.0,0.1,15000)
    budget: {frames: 30_000, eval_every_frames: 10_000, eval_episodes: 5}
    sweep:
      agent.lr: [1.0e-4, 1.0e-3]
    run: {trace_every_updates: 50, checkpoint_frames: [], resumable_every_frames: 10_000}

  sac-vs-drqv2-cpu:
    doc: >-
      which algorithm varies more across seeds: Stable-Baselines3's SAC against our DrQ-v2 from states
      on walker walk, 5 seeds, lr-cpu's budget (30k frames, 5 evaluation episodes every 10k). The
      DrQ-v2 block is lr-cpu's baseline at lr 1e-4, so those runs are shared (trained once in a
      database; docs/results' two folders come from two databases trained on two CPUs, so their
      numbers for these ids differ: docs/results/sac-vs-drqv2-cpu/README.md).
    tasks: [walker_walk]
    seeds: 5
    env: {obs: states}
    budget: {frames: 30_000, eval_every_frames: 10_000, eval_episodes: 5}
    run: {trace_every_updates: 50, checkpoint_frames: [], resumable_every_frames: 10_000}
    blocks:
      - methods: [baseline]
        agent:
          hidden_dim: 256
          replay_capacity: 100_000
          stddev_schedule: linear(1.0,0.1,15000)
      - methods: [sb3_sac]

  pnorm-cpu:
    doc: >-
      a first look at penultimate normalisation at a high learning rate (docs/results/pnorm-cpu):
      baseline vs both pnorm at lr 1e-3, 3 seeds, the lr-cpu settings (the baseline runs are
      lr-cpu's seeds 0..2, trained once)
    methods: [baseline, both_pnorm]
    tasks: [walker_walk]
    seeds: 3
    env: {obs: states}
    agent:
      hidden_dim: 256
      replay_capacity: 100_000
      stddev_schedule: linear(1.0,0.1,15000)
    budget: {frames: 30_000, eval_every_frames: 10_000, eval_episodes: 5}
    sweep:
      agent.lr: [1.0e-3]
    run: {trace_every_updates: 50, checkpoint_frames: [], resumable_every_frames: 10_000}

  pixels-cpu:
    doc: >-
      the pixel agent against the published DrQ-v2 curves (docs/results/pixels-cpu): baseline from
      pixels with the appendix hyperparameters, nothing narrowed (84x84, frame stack 3, action
      repeat 2, hidden 1024, batch 256), on the two cartpole balance tasks where the published runs
      have learned by frame 40,000 (1000 +- 0 on balance sparse, 835 +- 193 on balance). The
      exploration schedule is the one the published runs were trained with: the reference code's
      easy-task schedule linear(1.0,0.1,100000) in agent steps (drqv2 cfgs/task/easy.yaml; both
      cartpole balance tasks are easy there), not the medium tasks' 500,000 of the appendix table.
      Compare with `varstudy report --study pixels-cpu --against drqv2` (drqv2: the imported curves).
      Precision auto: bf16 autocast where the CPU or GPU computes it natively (AVX512-BF16, AMX, compute
      capability 8.0+; its speed there: docs/results/pixels-cpu), fp32 elsewhere; each attempt
      records the precision it trained in. The reference trains in fp32 (a CPU without native bf16 too).
    methods: [baseline]
    tasks: [cartpole_balance_sparse, cartpole_balance]
    seeds: 1
    agent:
      stddev_schedule: linear(1.0,0.1,100000)
      precision: auto
    budget: {frames: 40_000, eval_every_frames: 10_000, eval_episodes: 10}
    run: {trace_every_updates: 100, checkpoint_frames: [], resumable_every_frames: 5_000}
