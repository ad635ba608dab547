#!/usr/bin/env bash
# The GPU work of this project as named stages, run on the device machine from the repo root after
# the packages it needs (warp-lang, newton, torchrl, tensordict, hydra, gymnasium, trimesh) were unpacked
# into /tmp/site (the device machine cannot reach a package registry):
#
#   bash scripts/gpu_session.sh probe        # self-check + small bench + CUDA smoke training (~3 min)
#   bash scripts/gpu_session.sh bench        # parity, simulator, wrapper, soak, CUDA smoke, SAC throughput (~6 min)
#   bash scripts/gpu_session.sh profile      # parity, simulator to 32768 envs, kernel + wrapper profile, CUDA smoke (~6 min)
#   bash scripts/gpu_session.sh core         # parity, simulator + wrapper to 16384 (sequential / CR / both parallel paths),
#                                            # wrapper with starts relaxed ahead, profile, TD-MPC2 vs torchrl (one 10-min call)
#   bash scripts/gpu_session.sh mini         # parity (both paths), simulator to 16384, short profile, presettle (~5 min)
#   bash scripts/gpu_session.sh bench_tdmpc2 # TD-MPC2 vs torchrl 0.15's port, eager (one 10-min call)
#   bash scripts/gpu_session.sh bench_compile  # compiled TD-MPC2 acting and updates (one 10-min call)
#   bash scripts/gpu_session.sh compile_probe  # eager vs compiled SAC and TD-MPC2 updates at experiment=gpu_short's sizes (~5 min)
#   bash scripts/gpu_session.sh sac_speed    # SAC updates: replay on host vs GPU, eager vs compiled (~6 min)
#   bash scripts/gpu_session.sh sac_a1       # SAC updates with replay on host / GPU, then single-task SAC on A1 (one 10-min call)
#   bash scripts/gpu_session.sh gpu_short    # the paper's protocol, short profile (one 10-min call)
#   bash scripts/gpu_session.sh gpu_short algo.agent.compile=true algo.agent.compile_mode=reduce-overhead
#                                            # the same with compiled updates (CUDA graphs)
#   bash scripts/gpu_session.sh gpu_study    # the study in ~25 GPU minutes: three 10-min calls in a row, each
#                                            # resuming the last (PIPELINE_LIMIT_S bounds each call's pipeline)
#   bash scripts/gpu_session.sh mesh_walls   # mesh-wall queries next to the analytic field, and a simulator step (~2 min)
#   bash scripts/gpu_session.sh sim_peak     # simulator only, sequential vs parallel paths to 65536 envs (~3 min)
#   bash scripts/gpu_session.sh ceiling      # the privileged oracle, push, scripted and random on gpu_short's
#                                            # evaluation episodes, then the oracle per task x patient (~8 min)
#
# Every stage writes JSON / CSV / logs under $OUT (the device tool brings that folder back).
set -uo pipefail
test -f /tmp/site/.complete || { echo "packages missing: redo the two-call unpack" >&2; exit 3; }
export PYTHONPATH=/tmp/site:$PWD PYTHONUNBUFFERED=1 WARP_CACHE_PATH=$PWD/.warp_cuda_cache
OUT=${OUT:-outputs/gpu}
RUNS=${RUNS:-/tmp/runs}  # full run directories stay on the machine; summaries are copied to $OUT
mkdir -p "$OUT" "$RUNS"
keep_run() {  # copy a run's small artefacts (the device tool brings back a limited number of files)
  mkdir -p "$OUT/$1" && cp "$RUNS/$1"/metrics.csv "$RUNS/$1"/train.log "$OUT/$1"/ 2>/dev/null
  tar czf "$OUT/$1/checkpoints.tgz" -C "$RUNS/$1" checkpoints/best.pt 2>/dev/null || true
}
sac_replay_bench() {  # the SAC training's batch shape, replay in host memory and in GPU memory, side by side
  timeout 70 python3 scripts/bench_train.py --algo sac --device cuda --num-envs 512 --steps 20 --updates 30 \
    --batch-size 128 --replay-device cpu cuda --replay-fill 500000 --json "$OUT/bench_train_sac_replay.json" 2>&1 \
    | tail -6
}
load_kernels() {  # load every kernel module on the GPU first: "(cached)" when a precompiled cache came along
  timeout 240 python3 scripts/precompile_cuda.py --load-on cuda:0 2>&1 | grep "^Module" | tee "$OUT/kernel_load.txt"
}
quiet() {  # drop Warp's module-load and banner lines from a command's output
  grep -v "^Module\|^Warp\|^   \|warn"
}
parity_both() {  # CPU/CUDA parity of the sequential path (trajectory kept) and of the parallel paths; limits $1 $2 s
  timeout "$1" python3 scripts/gpu_check.py --device cuda:0 --skip-cases \
    --cpu-reference .device-carry/parity/parity_cpu.npz --save-trajectory "$OUT/parity_cuda.npz" \
    --json "$OUT/gpu_parity.json" 2>&1 | quiet
  timeout "$2" python3 scripts/gpu_check.py --device cuda:0 --skip-cases --paths parallel \
    --cpu-reference .device-carry/parity/parity_cpu.npz --json "$OUT/gpu_parity_parallel.json" 2>&1 | quiet
}
sim_paths() {  # the simulator's three solver paths at 1, 4096 and 16384 environments; limit $1 s
  timeout "$1" python3 scripts/bench_sim.py --device cuda:0 --num-envs 1 4096 16384 --steps 8 \
    --paths sequential cyclic_reduction parallel --json "$OUT/bench_sim_cuda.json" 2>&1 | quiet
}
trap 'tar czf "$OUT/warp_cuda_cache.tgz" .warp_cuda_cache 2>/dev/null' EXIT
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader | tee "$OUT/gpu.txt"
stage=${1:?stage: probe | bench | profile | core | mini | bench_tdmpc2 | bench_compile | compile_probe | sac_speed | sac_a1 | ceiling | gpu_short | gpu_study | mesh_walls | sim_peak}
shift
case "$stage" in
  probe)
    python3 scripts/gpu_check.py --device cuda:0 --cpu-reference .device-carry/parity/parity_cpu.npz \
      --save-trajectory "$OUT/parity_cuda.npz" --json "$OUT/gpu_check.json" 2>&1 | tee "$OUT/gpu_check.log"
    python3 scripts/bench_sim.py --device cuda:0 --num-envs 1 1024 4096 --steps 8 \
      --json "$OUT/bench_sim_probe.json" 2>&1 | tee "$OUT/bench_sim_probe.log"
    for algo in sac tdmpc2; do
      python3 scripts/train.py algo=$algo experiment=smoke env.device=cuda hydra.run.dir="$RUNS/smoke_$algo" \
        2>&1 | tail -20
      keep_run smoke_$algo
    done
    ;;
  bench)
    timeout 60 python3 scripts/gpu_check.py --device cuda:0 --skip-cases \
      --cpu-reference .device-carry/parity/parity_cpu.npz --save-trajectory "$OUT/parity_cuda.npz" \
      --json "$OUT/gpu_parity.json" 2>&1 | tail -4
    timeout 150 python3 scripts/bench_sim.py --device cuda:0 --num-envs 1 64 256 1024 4096 16384 --steps 8 \
      --json "$OUT/bench_sim_cuda.json" 2>&1 | grep -v "^Module\|^Warp\|^ \|warn"
    timeout 60 python3 scripts/soak.py --device cuda:0 --num-envs 4096 --steps 200 --check-every 25 \
      --json "$OUT/soak_cuda.json" 2>&1 | tail -3
    timeout 60 python3 scripts/train.py algo=sac experiment=smoke env.device=cuda hydra.run.dir="$RUNS/smoke_sac" \
      2>&1 | tail -4
    keep_run smoke_sac
    timeout 90 python3 scripts/bench_train.py --algo sac --device cuda --num-envs 256 1024 --steps 20 --updates 100 \
      --json "$OUT/bench_train_sac.json" 2>&1 | tail -5
    ;;
  profile)
    timeout 120 python3 scripts/gpu_check.py --device cuda:0 --skip-cases \
      --cpu-reference .device-carry/parity/parity_cpu.npz --save-trajectory "$OUT/parity_cuda.npz" \
      --json "$OUT/gpu_parity.json" 2>&1 | quiet
    timeout 150 python3 scripts/bench_sim.py --device cuda:0 --num-envs 1 1024 4096 16384 32768 --steps 8 \
      --json "$OUT/bench_sim_cuda.json" 2>&1 | grep -v "^Module\|^Warp\|^ \|warn"
    timeout 120 python3 scripts/profile_sim.py --device cuda:0 --num-envs 1 4096 16384 --steps 5 \
      --json "$OUT/profile_sim_cuda.json" 2>&1 | grep -v "^Module\|^Warp\|^   [\"/]\|warn\|USDT"
    for algo in sac tdmpc2; do
      timeout 100 python3 scripts/train.py algo=$algo experiment=smoke env.device=cuda \
        hydra.run.dir="$RUNS/smoke_$algo" 2>&1 | tail -3
      keep_run smoke_$algo
    done
    ;;
  core)  # the most measurements one call can hold, most needed first
    load_kernels
    parity_both 100 60
    sim_paths 150
    timeout 90 python3 scripts/bench_sim.py --device cuda:0 --num-envs 4096 16384 --steps 8 --staggered \
      --presettle off on --json "$OUT/bench_sim_presettle_cuda.json" 2>&1 | quiet
    timeout 60 python3 scripts/profile_sim.py --device cuda:0 --num-envs 1 4096 --steps 3 --paths parallel \
      --json "$OUT/profile_sim_cuda.json" 2>&1 | grep -v "^Module\|^Warp\|^   [\"/]\|warn\|USDT"
    timeout 110 python3 scripts/bench_tdmpc2.py --device cuda --num-envs 1 16 256 1024 4096 --torchrl-max-envs 16 \
      --train-envs 256 --steps-per-collect 2 --train-batches 1 --repeats 3 \
      --json "$OUT/bench_tdmpc2_cuda.json" 2>&1 | tail -25
    ;;
  mini)  # for the last few minutes of a session's device time: the kernel measurements only
    load_kernels
    parity_both 75 45
    sim_paths 80
    timeout 40 python3 scripts/profile_sim.py --device cuda:0 --num-envs 4096 --steps 3 --paths parallel \
      --json "$OUT/profile_sim_cuda.json" 2>&1 | grep -v "^Module\|^Warp\|^   [\"/]\|warn\|USDT"
    timeout 70 python3 scripts/bench_sim.py --device cuda:0 --num-envs 4096 --steps 8 --staggered \
      --presettle off on --json "$OUT/bench_sim_presettle_cuda.json" 2>&1 | quiet
    ;;
  bench_tdmpc2)
    timeout 560 python3 scripts/bench_tdmpc2.py --device cuda --num-envs 1 16 256 1024 4096 --torchrl-max-envs 64 \
      --train-envs 16 256 --steps-per-collect 2 --train-batches 2 --repeats 5 \
      --json "$OUT/bench_tdmpc2_cuda.json" 2>&1 | tail -25
    ;;
  bench_compile)
    timeout 560 python3 scripts/bench_tdmpc2.py --device cuda --frameworks ours --compile --compile-mode reduce-overhead \
      --num-envs 1 16 256 1024 4096 --train-envs 256 --steps-per-collect 2 --train-batches 2 --repeats 5 \
      --json "$OUT/bench_tdmpc2_cuda_compile.json" 2>&1 | tail -15
    ;;
  compile_probe)  # whether compiled updates pay at experiment=gpu_short's sizes: eager and compiled side by side
    for algo in sac tdmpc2; do
      timeout 230 python3 scripts/bench_train.py --algo "$algo" --device cuda --num-envs 256 --steps 10 --updates 60 \
        --compile --compile-mode reduce-overhead --replay-device cuda --override experiment=gpu_short \
        --json "$OUT/bench_train_${algo}_compile.json" 2>&1 | quiet | tail -6
    done
    ;;
  sac_speed)  # SAC update speed: replay on host vs GPU, then eager vs compiled (~6 min)
    sac_replay_bench
    timeout 300 python3 scripts/bench_train.py --algo sac --device cuda --num-envs 512 --steps 20 --updates 60 \
      --batch-size 128 --compile --compile-mode reduce-overhead --replay-device cuda --replay-fill 200000 \
      --json "$OUT/bench_train_sac_compile.json" 2>&1 | tail -5
    ;;
  sac_a1)
    sac_replay_bench
    python3 scripts/train.py algo=sac experiment=gpu_sac_a1 hydra.run.dir="$RUNS/sac_a1" "$@" 2>&1 | tail -40
    keep_run sac_a1
    # what is left of the call: where a simulator step's time goes (profile stage, smaller)
    timeout 45 python3 scripts/profile_sim.py --device cuda:0 --num-envs 4096 --steps 3 \
      --json "$OUT/profile_sim_cuda.json" 2>&1 | grep -v "^Module\|^Warp\|^   [\"/]\|warn\|USDT"
    ;;
  mesh_walls)  # what a lumen-mesh wall costs on CUDA: query ns per node, accuracy, a simulator step
    timeout 240 python3 scripts/bench_sdf.py --device cuda:0 --mesh tests/envs/data/carotid_open.json \
      --num-envs 4096 --num-points 280 --repeats 10 --sim-steps 5 --grid-voxels 0.5 2>&1 | quiet \
      | tee "$OUT/bench_sdf_mesh_cuda.txt"
    ;;
  sim_peak)  # the least device time that still answers "how many env-steps/s at full occupancy"
    timeout 200 python3 scripts/bench_sim.py --device cuda:0 --num-envs 4096 16384 65536 --steps 8 \
      --paths sequential parallel --json "$OUT/bench_sim_peak_cuda.json" 2>&1 | quiet
    ;;
  ceiling)  # which tasks can be solved: privileged controllers on the study's episodes, ten patients
    load_kernels
    # gpu_short's 100 evaluation episodes (seed 1000003, every patient x task pair in turn)
    timeout 280 python3 scripts/evaluate.py "agents=[oracle,push,scripted,random]" episodes=100 num_envs=100 \
      device=cuda seed=1000003 tasks=all patients=all out="$RUNS/ceiling_eval" 2>&1 | quiet | tail -30
    for f in table.md failures.md episodes.json; do cp "$RUNS/ceiling_eval/$f" "$OUT/ceiling_$f" 2>/dev/null; done
    # the oracle on 10 episodes of every task x patient pair (500, one batch)
    timeout 240 python3 scripts/evaluate.py "agents=[oracle]" episodes=500 num_envs=500 device=cuda seed=1000003 \
      tasks=all patients=all out="$RUNS/ceiling_pairs" 2>&1 | quiet | tail -12
    cp "$RUNS/ceiling_pairs/episodes.json" "$OUT/ceiling_pairs_episodes.json" 2>/dev/null
    # with the training's scale augmentation (0.7-1.3), 20 episodes per task
    timeout 200 python3 scripts/scripted_baseline.py --controller oracle --episodes 20 --patients all \
      --num-envs 20 --seed 1000003 --device cuda --json "$OUT/oracle_augmented.json" 2>&1 | quiet
    ;;
  gpu_short|gpu_study)  # the protocol: the 10-minute smoke, or the study in three calls (each resumes the last)
    load_kernels
    # A limit under the call's, so that whatever finished comes back; re-running this stage on the
    # same warm machine resumes the unfinished stage (the pipeline caches every stage).
    timeout "${PIPELINE_LIMIT_S:-560}" python3 scripts/pipeline.py experiment=$stage \
      hydra.run.dir="$RUNS/$stage" "$@" 2>&1 | quiet | tail -60
    # The device brings back at most 8 files: the tables as they are, everything else in two archives
    # (the report and each stage's metrics and marker; the trained agents without optimiser state).
    cp "$RUNS/$stage/report/table.md" "$OUT/table2.md" 2>/dev/null
    cp "$RUNS/$stage/report/single_task/table.md" "$OUT/table1.md" 2>/dev/null
    (cd "$RUNS/$stage" && { ls -d report pipeline.json 2>/dev/null; find . -name metrics.csv -o -name stage_done.json \
      -o -name train.log; } | tar czf "$OUT/${stage}_results.tgz" -T -) 2>/dev/null
    # The multi-task agents in half precision, one file each (all seven agents in float32 are ~100 MB,
    # over the device tool's 16 MiB per file).
    python3 scripts/export_weights.py --pipeline "$RUNS/$stage" --out-dir /tmp/weights --half 2>&1 | tail -8
    cp /tmp/weights/multi_task_*.pt "$OUT"/ 2>/dev/null
    ;;
  *)
    echo "unknown stage '$stage'; valid: probe, bench, profile, core, mini, bench_tdmpc2, bench_compile, compile_probe, sac_speed, sac_a1, ceiling, gpu_short, gpu_study, mesh_walls, sim_peak" >&2
    exit 2
    ;;
esac
