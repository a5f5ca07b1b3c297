# Every stage's parameters, one section per stage (design: Stages and params), read by every `sgf` command (--params FILE)
# and by dvc.yaml. Any key can be overridden with --set section.key=value (or `dvc exp run -S
# section.key=value`), and most have their own flag (see `sgf COMMAND --help`). An unknown key or a value of
# the wrong type stops any command before it starts, naming the key. Every key is listed: DVC reruns a stage
# when a key it depends on changes here.

# The task every stage shares (the grid's cells set name and n_agents themselves).
task:
  name: rendezvous                    # rendezvous | pursuit | vicsek | any other of sgf_cli/task_names.py
  n_agents: 5                         # number of agents N
  params: {}                          # any task constant, e.g. {max_steps: 100}

# sgf train-expert: MAPPO on the true reward (or the task's scripted rule). The actor is wide and deep
# (hidden, layers): pursuit's cornering law is a hard fit.
train_expert:
  expert: auto                        # auto (vicsek: scripted, else mappo) | mappo | scripted (the task's rule or law,
                                      # evaluated, no training)
  iterations: 100                     # MAPPO iterations in all, counting resumed ones
  num_envs: 64                        # worlds stepped together per rollout
  rollout_steps: 100                  # env steps of every world per rollout
  epochs: 5                           # passes over each rollout
  minibatches: 4                      # minibatches per pass
  lr: 0.0003                          # the actor's learning rate
  critic_lr: 0.001                    # the critic's learning rate
  gamma: 0.99                         # discount (also AIRL's shaping term)
  gae_lambda: 0.95                    # GAE lambda
  clip: 0.2                           # PPO's ratio clip
  value_clip: 0.0                     # in normalised value units (0: off; 0.2 stalled the critic, measured)
  entropy_coef: 0.0                   # entropy bonus
  max_grad_norm: 0.5                  # gradient norm clip
  hidden: 128                         # actor: `layers` tanh layers of this width
  layers: 3                           # tanh layers of the actor and of the critic
  critic_hidden: 64                   # critic: `layers` tanh layers of this width
  log_std_init: -1.2                  # the policy's log std at the start (-1.2: std 0.3, to explore around a warm
                                      # start)
  warm_start: auto                    # fit the actor to a law first (DAgger), then MAPPO: auto = the task's teacher
                                      # (pursuit: cornering, else scripted) | scripted | cornering | none
  warm_start_rounds: 12               # DAgger rounds of the warm start
  warm_start_samples: 80000           # agent-steps per round (worlds = samples / (steps * N)): the cornering law needs
                                      # about 1 M in all (N = 4: -96 with 1 M, -148 with 0.4 M)
  warm_start_steps: 250               # env steps of every world per round
  warm_start_epochs: 40               # training per round, in passes over one round's worth of samples
  critic_warmup: 10                   # first iterations that train only the critic (so a warm start is not undone)
  device: cpu                         # cpu | cuda | cuda:K: where the worlds and networks live (random draws stay on
                                      # the CPU, so a seed starts the same run on any device)
  seed: 0                             # random seed
  checkpoint_every: 10                # iterations between checkpoints (and always at the end)
  eval_episodes: 100                  # episodes of the final evaluation, beside the task's laws and the random policy
  eval_seed: 12345                    # seed of the final evaluation

# sgf collect: the expert's demonstrations (whole episodes) to Parquet.
collect:
  expert: data/expert                 # 'scripted' (the task's law or rule, the Vicsek rule with its noise), another law
                                      # of the task (pursuit: 'cornering'), 'random', or a trained checkpoint (a folder
                                      # with policy.pt or expert.json, or a policy.pt file)
  episodes: 100                       # whole episodes to record
  seed: 1                             # random seed; the same as `sgf rollout --seed` gives the same episodes
  deterministic: true                 # a trained expert's mean actions (false: sampled ones)
  with_obs: false                     # also store obs/next_obs (derivable from the states by observe)
  num_envs: 256                       # worlds stepped together (as sgf rollout batches them, so seeds agree)

# sgf augment: SGDA, every demo under every element of the group.
augment:
  group: D4                           # the group whose images are added, e.g. D4
  approximate: false                  # accept a group that is not an exact symmetry of the task
  check: 0                            # replay this many random augmented rows through the simulator and print the
                                      # largest deviation from their stored next states
  seed: 0                             # which rows the check replays

# sgf train: MA-GAIL / MA-AIRL with a MAPPO generator. The grid's cells take algo, sgda, sad, n_demos
# and seed from the cell and everything else (the per-cell budget) from here.
train:
  algo: ma-airl                       # ma-gail | ma-airl | bc (behaviour cloning: the reference, no reward)
  sgda: true                          # learn from the augmented demos file (SGDA); false: the original file
  sad: true                           # symmetry-aware discriminator loss L + L_S
  n_demos: 100                        # M: joint transitions (or episodes, see demo_unit) taken from the file's start
  demo_unit: transitions              # what M counts: transitions (the paper's M) | episodes
  iterations: 150                     # rounds: adversarial ones (one rollout, disc_steps discriminator steps, one MAPPO
                                      # update; rendezvous N = 10 with the state input is still improving at 60-100), or
                                      # sgf retrain's MAPPO ones
  num_envs: 32                        # worlds stepped together per rollout
  rollout_steps: 100                  # env steps of every world per rollout
  epochs: 5                           # passes over each rollout
  minibatches: 4                      # minibatches per pass
  lr: 0.0003                          # the actor's learning rate
  critic_lr: 0.001                    # the critic's learning rate
  gamma: 0.99                         # discount (also AIRL's shaping term)
  gae_lambda: 0.95                    # GAE lambda
  clip: 0.2                           # PPO's ratio clip
  value_clip: 1.0                     # in normalised value units (0: off; 0.2 stalled the critic, measured)
  entropy_coef: 0.0                   # entropy bonus
  max_grad_norm: 0.5                  # gradient norm clip
  hidden: 64                          # actor: `layers` tanh layers of this width
  layers: 2                           # tanh layers of the actor and of the critic
  critic_hidden: 128                  # critic: `layers` tanh layers of this width
  log_std_init: -0.5                  # the policy's log std at the start (-1.2: std 0.3, to explore around a warm
                                      # start)
  critic_warmup: 0                    # first iterations that train only the critic (so a warm start is not undone)
  disc_steps: 8                       # discriminator steps per round
  disc_batch: 512                     # transitions per side per discriminator step
  disc_lr: 0.001                      # the discriminator's learning rate
  disc_hidden: 64                     # the discriminator's two hidden layers' width
  shared_disc: false                  # one discriminator network for all agents instead of D_1..D_N
  disc_input: state                   # state: the paper's D_i(s, a_i, s') on the global state | obs: agent i's (o, a,
                                      # o'), from which rendezvous is learnt with 10 transitions
  gail_reward: logit                  # logit: log D - log(1-D) | neg_log: -log(1-D)
  state_only: false                   # AIRL: reward g(o) instead of g(o, a)
  plateau_window: 0                   # stop before `iterations` once the true return's moving average over this many
                                      # rounds has not improved on its earlier best for as many rounds; 0: off
  plateau_tol: 0.05                   # ...by more than this fraction of the range the average has covered
  bc_steps: 2000                      # algo bc: minibatch steps of the actor's mean onto the demo actions
  bc_batch: 512                       # per-agent rows per behaviour cloning step
  bc_lr: 0.001                        # behaviour cloning's learning rate
  bc_warm_start: false                # ma-gail/ma-airl: start the generator from BC on the run's own demos (every
                                      # method alike, with these bc_ keys); false: a random start, as the paper
  device: cpu                         # cpu | cuda | cuda:K (as train_expert.device)
  retrain_reward: g                   # sgf retrain's frozen reward: g (AIRL's disentangled reward; GAIL: its logit) |
                                      # shaped (AIRL's f = g + gamma h(s') - h(s)) | soft (the adversarial generator's
                                      # own: AIRL's f - log pi, with the fresh policy's log pi)
  reward_snapshots: []                # rounds after which the discriminator is kept too (OUT/snapshots/rNNN/disc.pt):
                                      # the reward as it stood mid-training, for sgf retrain --snapshot
  retrain_snapshot: 0                 # sgf retrain: freeze the reward of this round's snapshot (one of the run's
                                      # reward_snapshots); 0: the final one
  retrain_restarts: 1                 # sgf retrain: fresh policies (seeds seed, seed+1, ...) trained retrain_probe
                                      # rounds each; the one earning the most learned reward over its last 10 trains on
                                      # (the true reward is not read); 1: one policy
  retrain_probe: 60                   # sgf retrain with restarts: rounds each fresh policy trains before the choice (a
                                      # take-off on rendezvous shows by round 40-70)
  checkpoint_every: 10                # rounds between checkpoints (and always at the end)
  seed: 0                             # random seed

# sgf evaluate: true return of the learned policy, beside the expert and a random policy.
evaluate:
  episodes: 100                       # evaluation episodes per policy, deterministic actions
  seed: 12345                         # random seed
  expert: ""                          # the expert to compare with; empty: the one recorded in the demos the model
                                      # learned from
  recovery_episodes: 8                # held-out episodes per policy for the reward-recovery correlations
  clip: true                          # also write OUT/clip.gif, the learned policy beside the expert on the first
                                      # episode

# sgf export: policy.onnx + policy.json for the robot side.
export:
  pairs: 8                            # recorded input/output pairs deploy re-checks
  seed: 0                             # seeds the states the pairs are recorded on
  atol: 0.0001                        # how far onnxruntime may differ from torch on the pairs
  opset: 17                           # the ONNX opset

# sgf deploy: the control loop on a fleet. dvc.yaml's deploy stage runs the in-process sim fleet
# (backend sim); for robots or the stand-in: --backend rosbridge --url ws://HOST:9090.
deploy:
  backend: sim                        # rosbridge (roslibpy to a rosbridge_server or sgf standin: robots) | sim (an
                                      # in-process simulated fleet on virtual time)
  url: "ws://127.0.0.1:9090"          # rosbridge WebSocket URL, e.g. ws://192.168.1.10:9090
  robots: 0                           # N alone: N Limos on /limoK/cmd_vel and /vrpn_client_node/limoK/pose, K = 1..N
                                      # (for pursuit the last is the prey); 0: the task's agents, +1 prey for pursuit
  config: ""                          # a fleet YAML (robots, topics, drives, roles, arena, scale, limits, rate), or
                                      # 'limo5', the packaged sample; empty: `robots` Limos
  duration: 30.0                      # seconds to run the loop
  rate: 0.0                           # command rate, Hz, a multiple of 1/dt; 0: the fleet config's (20 Hz for the
                                      # default Limos)
  arm: false                          # allow non-zero commands to a non-loopback URL (without it a run there is a dry
                                      # run publishing zeros)
  heading_test: true                  # preflight: nudge each robot forward a few cm and refuse to start if it moves
                                      # against its reported yaw (armed or loopback only)
  pose_wait: 3.0                      # s to wait for every robot's first pose
  connect_timeout: 5.0                # s to wait for the bridge
  stop_timeout: 30.0                  # s to keep reconnecting and sending the final zeros until they are confirmed
  seed: 0                             # the sim backend's start poses and noise; the random policy

# The small default grid (dvc.yaml stages grid_*, outputs under data/grid): every combination of
# these lists is a cell (task, N, M, algo, variant, seed); variant none = MA-GAIL/MA-AIRL, normal =
# SGDA only, sad = SGDA + SAD (the paper's S- methods). Each task x agents gets an expert and demos.
grid:
  tasks: [rendezvous]
  agents: [5]
  demos: [100]                        # M, joint transitions (train.demo_unit)
  algos: [ma-gail, ma-airl]
  variants: [none, normal, sad]
  seeds: [0, 1]

# The paper's full grid (dvc.yaml stages paper_*, outputs under data/paper): the main figure and the
# SAD ablation at N = main_agents over each task's demos, the agent-count table at count_agents over
# count_demos. Off while extent is []; the switch: dvc exp run -S 'paper.extent=[full]' (or sgf sweep --paper).
paper:
  extent: []
  seeds: [0, 1, 2, 3, 4]
  algos: [ma-gail, ma-airl]
  agents: [5, 10, 15, 20]             # teams: every task x these N
  main_agents: [10]                   # main figure + ablation
  main_variants: [none, normal, sad]
  rendezvous_demos: [100, 300, 500, 700]
  pursuit_demos: [500, 1000, 1500, 2000]
  vicsek_demos: [100, 300, 500, 700]
  count_agents: [5, 15, 20]           # agent-count table (+ N = 10 above)
  count_variants: [none, sad]
  rendezvous_count_demos: [300]
  pursuit_count_demos: [1000]
  vicsek_count_demos: [300]

# The sample-efficiency study (outputs under study.root; `sgf sweep --study` runs it, `sgf study` reports it):
# per task, the normalised score against M of every method, demos-to-90% and the symmetry multiplier. Every
# combination of the lists is a cell; its teams and cells take the params above plus `sets`. The claims are
# tested (rank test, Holm) only at each task's M in `confirm`, chosen beforehand on validation seeds in another
# root: sgf sweep --study --set study.root=docs/results/study-pilot --set 'study.seeds=[100,101]' \
#   --set 'study.confirm_seeds=[]' --set evaluate.seed=777
study:
  extent: []                          # [full] adds the study's cells to sgf sweep (what --study does)
  root: docs/results/study            # cells' metrics.json are committed there (models and demos are not)
  tasks: [rendezvous, vicsek, pursuit]
  agents: [10]
  demos:                              # M on a log grid, per task
    rendezvous: [10, 30, 100, 300, 1000]
    vicsek: [10, 30, 100, 300, 1000]
    pursuit: [100, 300, 1000, 2000]
  algos: [ma-airl, ma-gail, bc]       # bc: behaviour cloning on the same demos, the reference
  variants: [none, normal, sad]
  seeds: [0, 1, 2, 3, 4]
  confirm:                            # per task, the confirmatory M where the claims are tested, chosen on its pilot
                                      # (seeds 100, 101, eval seed 777) by a rule fixed beforehand: the M of the largest
                                      # mean score gap S- minus baseline
    rendezvous: 300
    vicsek: 30                        # (vicsek's pilot gaps: -0.13, +0.19, +0.06, -0.07, +0.13 at M = 10 ... 1000)
    pursuit: 1000                     # (the one M its adversarial pilot ran: gap +0.10; BC + SGDA - BC +0.19)
  confirm_seeds: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9]  # the seeds at the confirmatory M: 5 against 5 can give no rank p below
                                      # 1/252, too few for the Holm family of the grid's claims
  retrain:                            # per task, the seeds whose confirmatory baseline and S- cells also train a fresh
                                      # policy on their frozen learned reward (sgf retrain) and score it
    rendezvous: [0, 1]
    vicsek: [0, 1, 2, 3, 4]           # (no reward form lifted one past 0.21 on the pilot: see docs/results)
  sets:                               # per task, overrides for its teams and cells (part of their hash)
    rendezvous: [train_expert.expert=scripted]  # the PD law is the expert (MAPPO's equals it: -25.71 vs -25.70)
    vicsek: [train_expert.expert=scripted]      # its rule (as auto), named as the cells made before were
                                      # (pursuit: none, so its expert is trained by MAPPO)

# sgf report: the paper's tables and main figure from the grid's metrics.
report:
  paper: ""                           # the published numbers (CSV); empty: the copy packaged with sgf

# sgf sweep: the grid's cells in parallel (a local process pool, or Ray).
sweep:
  backend: local                      # local (a process pool) | ray
  jobs: 0                             # cells at once; 0: the machine's cores (local) or the cluster's CPUs / threads
                                      # (ray)
  address: ""                         # ray: an existing cluster (e.g. ray://host:10001 or host:6379); empty: a local
                                      # Ray
  threads: 1                          # torch threads per job (small tensors: one is fastest, and jobs fill the cores)
