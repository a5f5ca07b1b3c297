# The pipeline as a DAG (design: Stages and params): `dvc repro` runs what changed, `dvc exp run -S train.n_demos=300` tries
# a change, `dvc metrics show|diff` and `dvc plots show` read the results. Every stage runs the `sgf` command
# a user would run at the shell, with params.yaml; each lists exactly the params keys it reads, so changing
# train.n_demos reruns train and what follows it, and nothing before; and the code it runs (below).
#
#   grid_expert@T-N -> grid_collect@T-N -> grid_augment@T-N -> grid@CELL ------------------> report
#                                                          \-> train -> export -> deploy --/
#                                                                   \-> evaluate
#   paper_* (the paper's full grid: only while paper.extent is [full])  -> paper_report@full
#
# A team (task T, N agents) is an expert, its demos and their D4 images, made once under data/grid/teams.
# A grid cell (sgf cell) is task T, N agents, M demos, algo, variant, seed: it trains on its team's demos
# (augmented for the variants normal and sad) and evaluates; `sgf sweep` runs the same cells in parallel
# and writes the same outputs (`dvc commit` then records them here).
#
# The one run (train, evaluate, export, deploy) is a separate example: the train section's own run, trained on
# the grid's team of task.name x task.n_agents (so the task section must name one of grid.tasks x
# grid.agents), whose policy is exported, deployed and put in the report's robot table. It is what `dvc exp
# run -S train.n_demos=...` changes: the grid's cells set algo, SGDA, SAD, M and the seed themselves, so no
# cell follows those keys. At the shipped params it is the same point as grid@rendezvous-5-100-ma-airl-sad-0
# (one cell's training again, the price of keeping the example's keys its own); experts and demos are never
# made twice.
#
# Code deps: the stage's module (stages/X.py) and the library code its results come from, by package. Not
# listed, as they do not change what a stage computes: the CLI (sgf_cli/cli.py: options to the stage), the
# params' parsing (sgf_cli/config.py: the values are the params above), logging, sgf_cli/errors.py,
# sgf_cli/task_names.py and stages/io.py (how outputs are written). A change to any listed path reruns the
# stage, so edit a shared package (sgf_cli/envs, sgf_cli/marl) knowing it reruns the grid.
#
# Metrics: every stage's metrics.json is its full record (identity, paths, hashes, curves: what sgf report,
# sgf study and the sweep read) inside its output; beside it scores.json holds only its finite numbers
# (stages.io.scores), which is what `dvc metrics show|diff` reads.

stages:
  # --- the small default grid (params: grid) ---------------------------------------------------------
  grid_expert: &team_expert
    vars:
      - root: data/grid
    matrix:
      task: ${grid.tasks}
      agents: ${grid.agents}
    cmd: sgf train-expert --params params.yaml --task ${item.task} --n-agents ${item.agents}
      --out ${root}/teams/${item.task}-n${item.agents}/expert
    deps:
      - stages/train_expert.py
      - stages/policies.py
      - stages/tracking.py
      - stages/runs.py
      - sgf_cli/marl
      - sgf_cli/envs
      - sgf_cli/symmetry
    params:
      - task.params
      - train_expert
    outs:
      - ${root}/teams/${item.task}-n${item.agents}/expert

  grid_collect: &team_collect
    vars:
      - root: data/grid
    matrix:
      task: ${grid.tasks}
      agents: ${grid.agents}
    cmd: sgf collect --params params.yaml --task ${item.task} --n-agents ${item.agents}
      --expert ${root}/teams/${item.task}-n${item.agents}/expert
      --out ${root}/teams/${item.task}-n${item.agents}/demos.parquet
    deps:
      - ${root}/teams/${item.task}-n${item.agents}/expert
      - stages/collect.py
      - stages/policies.py
      - sgf_cli/data
      - sgf_cli/marl
      - sgf_cli/envs
      - sgf_cli/symmetry
    params:
      - task.params
      - collect.episodes
      - collect.seed
      - collect.deterministic
      - collect.with_obs
      - collect.num_envs
    outs:
      - ${root}/teams/${item.task}-n${item.agents}/demos.parquet

  grid_augment: &team_augment
    vars:
      - root: data/grid
    matrix:
      task: ${grid.tasks}
      agents: ${grid.agents}
    cmd: sgf augment --params params.yaml --task ${item.task} --n-agents ${item.agents}
      --in ${root}/teams/${item.task}-n${item.agents}/demos.parquet
      --out ${root}/teams/${item.task}-n${item.agents}/demos_aug.parquet
    deps:
      - ${root}/teams/${item.task}-n${item.agents}/demos.parquet
      - stages/augment.py
      - sgf_cli/data
      - sgf_cli/envs
      - sgf_cli/symmetry
    params:
      - task.params
      - augment
    outs:
      - ${root}/teams/${item.task}-n${item.agents}/demos_aug.parquet

  grid: &cell
    vars:
      - root: data/grid
    matrix:
      task: ${grid.tasks}
      agents: ${grid.agents}
      demos: ${grid.demos}
      algo: ${grid.algos}
      variant: ${grid.variants}
      seed: ${grid.seeds}
    cmd: sgf cell --params params.yaml --root ${root} --task ${item.task} --n-agents ${item.agents}
      --demos ${item.demos} --algo ${item.algo} --variant ${item.variant} --seed ${item.seed}
    deps:
      - ${root}/teams/${item.task}-n${item.agents}/expert
      - ${root}/teams/${item.task}-n${item.agents}/demos.parquet
      - ${root}/teams/${item.task}-n${item.agents}/demos_aug.parquet
      - stages/cell.py  # sgf train, then sgf evaluate: the code of both
      - stages/grid.py
      - stages/train.py
      - stages/tracking.py
      - stages/runs.py
      - stages/evaluate.py
      - stages/policies.py
      - stages/render.py
      - sgf_cli/irl
      - sgf_cli/marl
      - sgf_cli/data
      - sgf_cli/envs
      - sgf_cli/symmetry
      - sgf_cli/evaluation
      - sgf_cli/methods.py
    params:  # the train section less what the cell sets (algo, sgda, sad, n_demos, seed): the per-cell budget
      - task.params
      - train.demo_unit
      - train.iterations
      - train.num_envs
      - train.rollout_steps
      - train.epochs
      - train.minibatches
      - train.lr
      - train.critic_lr
      - train.gamma
      - train.gae_lambda
      - train.clip
      - train.value_clip
      - train.entropy_coef
      - train.max_grad_norm
      - train.hidden
      - train.layers
      - train.critic_hidden
      - train.log_std_init
      - train.critic_warmup
      - train.disc_steps
      - train.disc_batch
      - train.disc_lr
      - train.disc_hidden
      - train.shared_disc
      - train.disc_input
      - train.gail_reward
      - train.state_only
      - train.plateau_window
      - train.plateau_tol
      - train.bc_steps
      - train.bc_batch
      - train.bc_lr
      - train.bc_warm_start
      - train.device
      - train.reward_snapshots
      - train.checkpoint_every
      - evaluate
    outs:
      - ${root}/cells/${item.task}-n${item.agents}-m${item.demos}-${item.algo}-${item.variant}-s${item.seed}/model
      - ${root}/cells/${item.task}-n${item.agents}-m${item.demos}-${item.algo}-${item.variant}-s${item.seed}/eval
      - ${root}/cells/${item.task}-n${item.agents}-m${item.demos}-${item.algo}-${item.variant}-s${item.seed}/metrics.json
    metrics:
      - ${root}/cells/${item.task}-n${item.agents}-m${item.demos}-${item.algo}-${item.variant}-s${item.seed}/scores.json

  # --- the one run of the params (on the grid's team of task.name x task.n_agents) ----------------------
  train:
    # With SGDA (train.sgda) the augmented demos, without it the original ones.
    cmd: >-
      sgf train --params params.yaml --out data/model
      --demos data/grid/teams/${task.name}-n${task.n_agents}/$(test "${train.sgda}" = true && echo demos_aug.parquet || echo demos.parquet)
    deps:
      - data/grid/teams/${task.name}-n${task.n_agents}/demos.parquet
      - data/grid/teams/${task.name}-n${task.n_agents}/demos_aug.parquet
      - stages/train.py
      - stages/tracking.py
      - stages/runs.py
      - sgf_cli/irl
      - sgf_cli/marl
      - sgf_cli/data
      - sgf_cli/envs
      - sgf_cli/symmetry
      - sgf_cli/methods.py
    params:
      - task
      - train
    outs:
      - data/model

  evaluate:
    cmd: sgf evaluate --params params.yaml --model data/model --out data/eval
    deps:
      - data/model
      - data/grid/teams/${task.name}-n${task.n_agents}/expert  # the expert the demos came from, beside the learned policy
      - stages/evaluate.py
      - stages/policies.py
      - stages/render.py
      - sgf_cli/evaluation
      - sgf_cli/irl
      - sgf_cli/marl
      - sgf_cli/data
      - sgf_cli/envs
      - sgf_cli/symmetry
      - sgf_cli/methods.py
    params:
      - task
      - evaluate
    outs:
      - data/eval

  export:
    cmd: sgf export --params params.yaml --policy data/model --out data/export
    deps:
      - data/model
      - stages/export.py
      - stages/policies.py
      - sgf_cli/deploy
      - sgf_cli/marl
      - sgf_cli/data
      - sgf_cli/envs
      - sgf_cli/symmetry
    params:
      - export
    outs:
      - data/export

  deploy:
    cmd: sgf deploy --params params.yaml --policy data/export --out data/deploy
    deps:
      - data/export
      - stages/deploy.py
      - sgf_cli/deploy
      - sgf_cli/envs
      - sgf_cli/symmetry
      - sgf_cli/resources/limo5.yaml  # deploy.config: limo5
    params:
      - task
      - deploy
    outs:
      - data/deploy

  report:
    cmd: sgf report --params params.yaml data/grid/cells data/deploy --out data/report
    deps:
      - data/grid/cells
      - data/deploy
      - stages/report.py
      - sgf_cli/evaluation
      - sgf_cli/methods.py
      - sgf_cli/resources/paper_results.csv
    params:
      - report
    outs:
      - data/report

  # --- the paper's full grid (params: paper; switched on by paper.extent: [full]) ----------------------
  paper_expert:
    <<: *team_expert
    vars:
      - root: data/paper
    matrix:
      extent: ${paper.extent}
      task: [rendezvous, pursuit, vicsek]
      agents: ${paper.agents}

  paper_collect:
    <<: *team_collect
    vars:
      - root: data/paper
    matrix:
      extent: ${paper.extent}
      task: [rendezvous, pursuit, vicsek]
      agents: ${paper.agents}

  paper_augment:
    <<: *team_augment
    vars:
      - root: data/paper
    matrix:
      extent: ${paper.extent}
      task: [rendezvous, pursuit, vicsek]
      agents: ${paper.agents}

  paper_rendezvous:  # main figure and SAD ablation
    <<: *cell
    vars:
      - root: data/paper
    matrix:
      extent: ${paper.extent}
      task: [rendezvous]
      agents: ${paper.main_agents}
      demos: ${paper.rendezvous_demos}
      algo: ${paper.algos}
      variant: ${paper.main_variants}
      seed: ${paper.seeds}

  paper_rendezvous_agents:  # the agent-count table
    <<: *cell
    vars:
      - root: data/paper
    matrix:
      extent: ${paper.extent}
      task: [rendezvous]
      agents: ${paper.count_agents}
      demos: ${paper.rendezvous_count_demos}
      algo: ${paper.algos}
      variant: ${paper.count_variants}
      seed: ${paper.seeds}

  paper_pursuit:
    <<: *cell
    vars:
      - root: data/paper
    matrix:
      extent: ${paper.extent}
      task: [pursuit]
      agents: ${paper.main_agents}
      demos: ${paper.pursuit_demos}
      algo: ${paper.algos}
      variant: ${paper.main_variants}
      seed: ${paper.seeds}

  paper_pursuit_agents:
    <<: *cell
    vars:
      - root: data/paper
    matrix:
      extent: ${paper.extent}
      task: [pursuit]
      agents: ${paper.count_agents}
      demos: ${paper.pursuit_count_demos}
      algo: ${paper.algos}
      variant: ${paper.count_variants}
      seed: ${paper.seeds}

  paper_vicsek:
    <<: *cell
    vars:
      - root: data/paper
    matrix:
      extent: ${paper.extent}
      task: [vicsek]
      agents: ${paper.main_agents}
      demos: ${paper.vicsek_demos}
      algo: ${paper.algos}
      variant: ${paper.main_variants}
      seed: ${paper.seeds}

  paper_vicsek_agents:
    <<: *cell
    vars:
      - root: data/paper
    matrix:
      extent: ${paper.extent}
      task: [vicsek]
      agents: ${paper.count_agents}
      demos: ${paper.vicsek_count_demos}
      algo: ${paper.algos}
      variant: ${paper.count_variants}
      seed: ${paper.seeds}

  paper_report:
    matrix:
      extent: ${paper.extent}
    cmd: sgf report --params params.yaml data/paper/cells data/deploy --out data/paper/report
    deps:
      - data/paper/cells
      - data/deploy
      - stages/report.py
      - sgf_cli/evaluation
      - sgf_cli/methods.py
      - sgf_cli/resources/paper_results.csv
    params:
      - report
    outs:
      - data/paper/report

# Results and curves for `dvc metrics show/diff` and `dvc plots show` (files inside the stages' outputs): the
# one run's team expert, model, evaluation and deploy (each grid cell declares its own scores.json above).
metrics:
  - data/grid/teams/${task.name}-n${task.n_agents}/expert/scores.json
  - data/model/scores.json
  - data/eval/scores.json
  - data/deploy/scores.json

plots:
  - data/grid/teams/${task.name}-n${task.n_agents}/expert/dvclive/plots/metrics:
      x: step
  - data/model/dvclive/plots/metrics:
      x: step
  - data/grid/teams/${task.name}-n${task.n_agents}/expert/learning_curve.png
  - data/model/learning_curve.png
  - data/eval/reward_landscape.png
  - data/eval/returns.png
  - data/report/main_figure.png
