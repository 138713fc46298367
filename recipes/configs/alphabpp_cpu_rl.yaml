# AlphaBPP with both of AlphaGo's policy stages before the search, for the issue's <= 2 hour
# CPU run on a shared 2-core machine (CUT-1, k=0, b=1, 10x10x10, rules "paper"):
# 1. supervised (pretrain_*): 64x6 nets fit the `best` heuristic's moves on 16,000 training
#    episodes, 4 epochs, lr 5e-4 x 0.7 per epoch (~20 minutes here; 81% agreement). A 32x4
#    net stops at ~77% agreement and ~2.5 points below its teacher (alphabpp_cpu_warm.yaml);
# 2. reinforcement (rl_*): self-critical policy gradient, each update on 32 training
#    sequences played once greedily (the baseline, as the paper's greedy run) and 4 times
#    sampled (rlpack/algorithms/self_critical.py); ~5.5 s an update here. In the 75-minute
#    run (806 updates) the held-out score rose from 72.2% (supervised start) to ~73%
#    (mean of the last 5 evaluations 73.2%, best 73.8%; docs/results/alphabpp_cut1_rl.png);
# 3. then the paper's search loop (below, as alphabpp_cpu_warm.yaml) for what iterations
#    are left (none in 75 minutes). With the 64x6 supervised net as prior the non-oracle
#    search at 24 simulations gains 0.8-1.6 points (docs/studies/search_cut1_sl64.json).
# Result: 70.1% on Zhao's CUT-1 (network_best.pt; the best heuristic: 69.5%).
# The run of docs/results/alphabpp.json, in two commands (the first is stage 1 alone):
#   python recipes/train.py --algo alphabpp --config recipes/configs/alphabpp_cpu_rl.yaml \
#       --rl-iterations 0 --iterations 1 --updates-per-iteration 0 --run-dir runs/alphabpp_cut1_sl64
#   timeout 75m python recipes/train.py --algo alphabpp --config recipes/configs/alphabpp_cpu_rl.yaml \
#       --pretrain-teacher '' --init-network runs/alphabpp_cut1_sl64/network.pt \
#       --run-dir runs/alphabpp_cut1_rl --no-progress
# (this file alone runs all stages in one run: python recipes/train.py --algo alphabpp
#  --config recipes/configs/alphabpp_cpu_rl.yaml). network_best.pt is chosen on the 200
# held-out generated sequences, never on a test set.
data: cut1
eval_data: cut1
bin_size: [10, 10, 10]
buffer_size: 1
rotations: 0
rules: paper
net_width: 64
net_depth: 6
# stage 1: supervised
pretrain_teacher: best
pretrain_episodes: 16000
pretrain_epochs: 4
pretrain_lr_decay: 0.7
lr: 0.0005
# stage 2: self-critical policy gradient
rl_iterations: 1000
rl_sequences: 32
rl_samples: 4
rl_lr: 0.00002
# stage 3: the search loop (alphabpp_cpu_warm.yaml's)
num_envs: 64
steps_per_iteration: 2
simulations: 24
oracle: true
rollout_temperature: 0.0
search_baseline: episode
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
checkpoint_every: 50
threads: 1
device: cpu
