# Cell cut1_k0_b3 of the seed paper's tables: cut1, k=0, b=3, teacher 'best'.
# Generated from rlpack/algorithms/cells.py (python -m rlpack.algorithms.cells);
# edit the table there, not this file. --iterations caps the whole run (the
# supervised stage and each RL update count one each). Run it with
#   python recipes/train.py --algo alphabpp --config recipes/configs/cells/cut1_k0_b3.yaml --run-dir runs/cut1_k0_b3
data: cut1
eval_data: cut1
rotations: 0
buffer_size: 3
pretrain_teacher: best
bin_size:
- 10
- 10
- 10
rules: paper
net_width: 64
net_depth: 6
precision: auto
pretrain_episodes: 16000
pretrain_epochs: 4
pretrain_lr_decay: 0.7
lr: 0.0005
rl_iterations: 4000
rl_sequences: 32
rl_samples: 4
rl_lr: 2.0e-05
num_envs: 64
steps_per_iteration: 2
simulations: 24
oracle: false
search_baseline: step
rollout_temperature: 0.0
search_dtype: bfloat16
replay_size: 150000
augment: true
min_replay: 2048
batch_size: 256
updates_per_iteration: 6
lr_step: 3000
lr_gamma: 0.5
iterations: 1200
eval_every: 25
eval_num: 200
checkpoint_every: 25
threads: 1
device: cpu
