# On the GPU machine (after tools/device/setup.sh): env throughput vs bare physics at 4096 worlds, the simulator's
# MuJoCo Warp steps/s, and a short training chunk; results into $OUT.
set -u
nvidia-smi --query-gpu=name --format=csv,noheader | tee "$OUT/gpu.txt"
timeout 150 python -m umi_wbc.train.bench --envs 4096 --seconds 5 | tail -1 | tee "$OUT/env_bench.json"
timeout 120 python -m umi_sim.bench --no-cpu-rtf --warp-worlds 1,4096 --device cuda:0 | tail -1 | tee "$OUT/sim_bench.json"
python -c "from umi_traj.generators import generate; generate('toss', count=200, seed=0).save('/tmp/toss.npz')"
timeout "${TRAIN_S:-200}" python -c "
import json
from umi_wbc.train.train import train
print(json.dumps(train('/tmp/toss.npz', '/tmp/wbc_run', iterations=${ITERS:-60}, num_envs=4096, device='cuda:0')))
" | tail -1 | tee "$OUT/train_result.json"
cp /tmp/wbc_run/controller.json /tmp/wbc_run/controller.pt "$OUT/" 2>/dev/null || true
