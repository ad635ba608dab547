#!/usr/bin/env bash
# The GPU work of this project as named stages, run on the device machine from the repo root after
# the two-call unpack recipe in ../shared/device/README.md (packages in /tmp/site):
#
#   bash scripts/gpu_session.sh probe        # self-check + small bench + CUDA smoke training (~3 min)
#   bash scripts/gpu_session.sh bench        # simulator, wrapper, SAC and TD-MPC2 benchmarks (~8 min)
#   bash scripts/gpu_session.sh sac_a1       # single-task SAC on A1, all ten patients (one 10-min call)
#   bash scripts/gpu_session.sh gpu_short    # the paper's protocol, short profile (one 10-min call)
#
# Every stage writes JSON / CSV / logs under $OUT (the device tool brings that folder back).
set -uo pipefail
test -f /tmp/site/.complete || { echo "packages missing: redo the two-call unpack" >&2; exit 3; }
export PYTHONPATH=/tmp/site:$PWD PYTHONUNBUFFERED=1 WARP_CACHE_PATH=$PWD/.warp_cuda_cache
OUT=${OUT:-outputs/gpu}
mkdir -p "$OUT"
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader | tee "$OUT/gpu.txt"
stage=${1:?stage: probe | bench | sac_a1 | gpu_short}
shift
case "$stage" in
  probe)
    python3 scripts/gpu_check.py --device cuda:0 --cpu-reference .device-carry/parity/parity_cpu.npz \
      --json "$OUT/gpu_check.json" 2>&1 | tee "$OUT/gpu_check.log"
    python3 scripts/bench_sim.py --device cuda:0 --num-envs 1 1024 4096 --steps 8 \
      --json "$OUT/bench_sim_probe.json" 2>&1 | tee "$OUT/bench_sim_probe.log"
    python3 scripts/train.py algo=sac experiment=smoke env.device=cuda hydra.run.dir="$OUT/smoke_sac" \
      2>&1 | tail -20
    python3 scripts/train.py algo=tdmpc2 experiment=smoke env.device=cuda hydra.run.dir="$OUT/smoke_tdmpc2" \
      2>&1 | tail -20
    ;;
  bench)
    python3 scripts/bench_sim.py --device cuda:0 --num-envs 1 64 256 1024 4096 16384 --steps 8 \
      --json "$OUT/bench_sim_cuda.json" 2>&1 | tee "$OUT/bench_sim_cuda.log"
    python3 scripts/soak.py --device cuda:0 --num-envs 4096 --steps 250 --check-every 25 \
      --json "$OUT/soak_cuda.json" 2>&1 | tail -5
    python3 scripts/bench_train.py --algo sac --device cuda --num-envs 256 1024 --steps 40 --updates 100 \
      --json "$OUT/bench_train_sac.json" 2>&1 | tail -8
    python3 scripts/bench_tdmpc2.py --device cuda --num-envs 1 16 256 1024 4096 \
      --json "$OUT/bench_tdmpc2_cuda.json" 2>&1 | tail -15
    ;;
  sac_a1)
    python3 scripts/train.py algo=sac experiment=gpu_sac_a1 hydra.run.dir="$OUT/sac_a1" "$@" 2>&1 | tail -40
    ;;
  gpu_short)
    python3 scripts/pipeline.py experiment=gpu_short hydra.run.dir="$OUT/gpu_short" "$@" 2>&1 | tail -60
    ;;
  *)
    echo "unknown stage '$stage'; valid: probe, bench, sac_a1, gpu_short" >&2
    exit 2
    ;;
esac
