# The paper's text (Roderick et al. 2018, after Mnih et al. 2015): every 1M frames, evaluate for
# 500k frames with the L0 at epsilon 0.01; episodes as long as the env allows.
protocol: paper
every_frames: 1000000
frames: 500000
epsilon: 0.01
max_episode_steps: null
