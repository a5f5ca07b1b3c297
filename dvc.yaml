# The pipeline as a DAG (design: Stages and params): `dvc repro` runs what changed, `dvc exp run -S train.n_demos=300` tries
# a change, `dvc metrics show|diff` and `dvc plots show` read the results. Every stage runs the `sgf` command
# a user would run at the shell, with params.yaml; each lists exactly the params keys it reads, so changing
# train.n_demos reruns train and what follows it, and nothing before.
#
#   train_expert -> collect -> augment -> train -> evaluate -> export -> deploy     (one run: the params)
#   grid_expert@T-N -> grid_collect@T-N -> grid_augment@T-N -> grid@CELL -> report  (the small default grid)
#   paper_* (the paper's full grid: only while paper.extent is [full])  -> paper_report@full
#
# A grid cell (sgf cell) is task T, N agents, M demos, algo, variant, seed: it trains on its team's demos
# (augmented for the variants normal and sad) and evaluates; `sgf sweep` runs the same cells in parallel
# and writes the same outputs (`dvc commit` then records them here).

stages:
  # --- one run ------------------------------------------------------------------------------------
  train_expert:
    cmd: sgf train-expert --params params.yaml --out data/expert
    params:
      - task
      - train_expert
    outs:
      - data/expert

  collect:
    cmd: sgf collect --params params.yaml --expert data/expert --out data/demos.parquet
    deps:
      - data/expert
    params:
      - task
      - collect.episodes
      - collect.seed
      - collect.deterministic
      - collect.with_obs
      - collect.num_envs
    outs:
      - data/demos.parquet

  augment:
    cmd: sgf augment --params params.yaml --in data/demos.parquet --out data/demos_aug.parquet
    deps:
      - data/demos.parquet
    params:
      - augment
    outs:
      - data/demos_aug.parquet

  train:
    # With SGDA (train.sgda) the augmented demos, without it the original ones.
    cmd: >-
      sgf train --params params.yaml --out data/model
      --demos $(test "${train.sgda}" = true && echo data/demos_aug.parquet || echo data/demos.parquet)
    deps:
      - data/demos.parquet
      - data/demos_aug.parquet
    params:
      - task
      - train
    outs:
      - data/model

  evaluate:
    cmd: sgf evaluate --params params.yaml --model data/model --out data/eval
    deps:
      - data/model
      - data/expert  # the expert the demos came from, beside the learned policy
    params:
      - task
      - evaluate
    outs:
      - data/eval

  export:
    cmd: sgf export --params params.yaml --policy data/model --out data/export
    deps:
      - data/model
    params:
      - export
    outs:
      - data/export

  deploy:
    cmd: sgf deploy --params params.yaml --policy data/export --out data/deploy
    deps:
      - data/export
    params:
      - task
      - deploy
    outs:
      - data/deploy

  # --- the small default grid (params: grid) ---------------------------------------------------------
  grid_expert: &team_expert
    vars:
      - root: data/grid
    matrix:
      task: ${grid.tasks}
      agents: ${grid.agents}
    cmd: sgf train-expert --params params.yaml --task ${item.task} --n-agents ${item.agents}
      --out ${root}/teams/${item.task}-n${item.agents}/expert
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
    params:  # the train section less what the cell sets (algo, sgda, sad, n_demos, seed): the per-cell budget
      - task.params
      - train.demo_unit
      - train.iterations
      - train.num_envs
      - train.rollout_steps
      - train.epochs
      - train.minibatches
      - train.lr
      - train.entropy_coef
      - train.hidden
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
      - train.checkpoint_every
      - evaluate
    outs:
      - ${root}/cells/${item.task}-n${item.agents}-m${item.demos}-${item.algo}-${item.variant}-s${item.seed}/model
      - ${root}/cells/${item.task}-n${item.agents}-m${item.demos}-${item.algo}-${item.variant}-s${item.seed}/eval
    metrics:
      - ${root}/cells/${item.task}-n${item.agents}-m${item.demos}-${item.algo}-${item.variant}-s${item.seed}/metrics.json

  report:
    cmd: sgf report --params params.yaml data/grid/cells data/deploy --out data/report
    deps:
      - data/grid/cells
      - data/deploy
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
    params:
      - report
    outs:
      - data/paper/report

# Results and curves for `dvc metrics show/diff` and `dvc plots show` (files inside the stages' outputs).
metrics:
  - data/expert/metrics.json
  - data/model/metrics.json
  - data/eval/metrics.json
  - data/deploy/metrics.json

plots:
  - data/expert/dvclive/plots/metrics:
      x: step
  - data/model/dvclive/plots/metrics:
      x: step
  - data/expert/learning_curve.png
  - data/model/learning_curve.png
  - data/eval/reward_landscape.png
  - data/eval/returns.png
  - data/report/main_figure.png
