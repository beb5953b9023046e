# The original implementation's own protocol (embedding_dqn/train.py, evaluate_agent_reward, in
# chrisgrimm/deep_abstract_q_network): every 250,000 steps, 12,500 steps long, L0 epsilon 0.001,
# each evaluation episode cut at 4,500 steps. Its Toy MR log (24 rooms and evaluation 1.00 at
# 3.25M steps) is read under this protocol; single life is the env's setting (env.lives=1).
protocol: original
every_frames: 250000
frames: 12500
epsilon: 0.001
max_episode_steps: 4500
