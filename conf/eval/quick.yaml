# The paper's evaluation rule (L0 at epsilon 0.01, episodes as long as the env allows) on a short
# schedule that the small grid worlds and the default job need: every 25k frames, for 5k frames.
protocol: quick
every_frames: 25000
frames: 5000
epsilon: 0.01
max_episode_steps: null
