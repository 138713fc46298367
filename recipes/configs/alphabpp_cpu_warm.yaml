# AlphaBPP with AlphaGo's supervised stage, for the issue's <= 2 hour CPU run on a shared
# 2-core machine (CUT-1, k=0, b=1, 10x10x10, rules "paper"). Same search, replay and loss as
# alphabpp_cpu.yaml, except:
# - before the first iteration the policy net fits the moves of the `best` heuristic on
#   16,000 training episodes (3 epochs, ~4.5 minutes here: 291k decisions, 72.5% agreement),
#   so the search starts from a ~67% prior instead of a random one (alphabpp_cpu.yaml's
#   cold start plateaued at ~59% for the network alone);
# - greedy rollouts (rollout_temperature 0) in the oracle search: with the supervised
#   network as prior, 24 simulations reach 85.2% on 48 held-out CUT-1 sequences against
#   81.6% with rollouts sampled at temperature 1 (the network alone: 65.9%;
#   docs/studies/search_cut1_sl.json);
# - a lower learning rate for the fine-tuning; 200 held-out sequences per evaluation
#   (network_best.pt is chosen on them, never on the test set).
# Result (docs/results/alphabpp.json): 66.7% on Zhao's CUT-1 after the supervised stage,
# 66.6% after 12 more minutes of this loop (182 iterations): the oracle's moves did not
# raise the network.
# The non-oracle variant: --no-oracle --search-baseline step --rollout-temperature 0
# (paired baselines; 68.2% in the same study, using only what the robot sees).
#   nohup timeout 60m .venv/bin/python recipes/train.py --algo alphabpp \
#       --config recipes/configs/alphabpp_cpu_warm.yaml --run-dir runs/alphabpp_cut1_warm \
#       --no-progress > runs/alphabpp_cut1_warm.log 2>&1 &
data: cut1
eval_data: cut1
bin_size: [10, 10, 10]
buffer_size: 1
rotations: 0
rules: paper
pretrain_teacher: best
pretrain_episodes: 16000
pretrain_epochs: 3
num_envs: 64
steps_per_iteration: 2   # 128 searched decisions per iteration
simulations: 24
oracle: true            # the search knows the sequence (the paper's training setting)
rollout_temperature: 0.0
search_baseline: episode
search_dtype: bfloat16
net_width: 32
net_depth: 4
replay_size: 150000
augment: true
min_replay: 2048
batch_size: 256
updates_per_iteration: 6
lr: 0.0005
lr_step: 3000            # updates; x0.5 each time
lr_gamma: 0.5
iterations: 1600         # `timeout` ends it first here (checkpoints every 50)
eval_every: 25
eval_num: 200
checkpoint_every: 50
threads: 1
device: cpu
