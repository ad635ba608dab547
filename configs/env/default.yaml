# The batched environment (envs/thrombonav_env.py); `options` are envs.config.EnvConfig fields.
num_envs: 16
device: cpu
patients: all            # all, or a list such as [P01, P02]
options:
  max_steps: 200
  augment: true
