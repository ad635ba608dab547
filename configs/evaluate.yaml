# scripts/evaluate.py: agents on the same fixed episodes -> tables, p-values, figures, records
# (algos/study/report.py run_evaluation). Episodes: the balanced schedule of envs/config.py (every
# patient x task pair in turn), the evaluation seed's starts and targets, no augmentation.
agents: []             # checkpoints (RUN/checkpoints/best.pt or latest.pt) and/or random
names: null            # one name per agent; null: the checkpoint's algorithm (sac, tdmpc2), random
episodes: 250          # paper: 250 evaluation episodes
num_envs: 16           # batch size (the episodes do not depend on it)
device: cpu            # cpu | cuda
seed: 1000003          # evaluation episode seed
tasks: trained         # trained (the first checkpoint's) | all | [A1, A2L, ...]
patients: trained      # trained | all | [P01, ...]
held_out: []           # patients kept out of training: evaluated on these, named in the table
env_options: {}        # other envs.config.EnvConfig fields, e.g. {max_steps: 200}
compare: null          # [name_a, name_b]: the pair of the p-value columns (default: the first two)
records: null          # an earlier episodes.csv/json: re-tabulate it instead of evaluating
out: ???               # output directory
hydra:
  run:
    dir: ${out}/.hydra_run
  job:
    chdir: false
