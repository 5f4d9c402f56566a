#!/usr/bin/env bash
# What the diffusion policy's GPU calls carry, made here in one command (docs/policy.md, "Training the toss policy
# there"): the cp312 wheels the GPU machine lacks, at the versions this project's .venv runs with, and the toss
# demonstrations rendered from the current scene, split to fit a call's 64 MiB carry. All of it under .dev/
# (git-ignored, so it travels only where a call names it):
#   .dev/whl/     diffusers and what it needs beyond the machine's torch/timm, the UMI dataset's zarr stack, pytest,
#                 mcap's compression packages
#   .dev/demos/toss96_64.zarr.zip and its parts .dev/dpart0/, .dev/dpart1/, ... (40 MiB each: with the ~10 MiB
#                 tree a call carries, one part and a returned checkpoint of ~13 MiB stay under 64 MiB; a 54 MiB
#                 part was refused there on 2026-12-24); --init CKPT copies a checkpoint into the last part's folder
#   .dev/gl/      the GL loader packages (glvnd, EGL, Vulkan; 0.4 MB) that let MuJoCo render with EGL there:
#                 `for f in .dev/gl/*.deb; do dpkg -x $f /; done; ldconfig` at the start of each call carrying them
# Usage: bash tools/device/policy_carry.sh [--no-demos] [--init CKPT]   (needs `make venv` first; ~10 minutes on a
# 2-core VM); it prints the calls to make.
set -euo pipefail
cd "$(dirname "$0")/../.."
PY=.venv/bin/python
[ -x "$PY" ] || { echo "no .venv here: run 'make venv' first" >&2; exit 1; }

# Not on the GPU machine: diffusers, its config/validation libraries, zarr 2 with its codecs (JPEG-XL images), and
# pytest with what it needs (the policy's GPU tests: tests/test_policy_camera.py), and the compression packages that
# mcap imports optionally (the bundle installs mcap with --no-deps; the recorder of `umi bench wbc`'s stack uses zstd).
WHEELS=(diffusers importlib_metadata omegaconf pyyaml dill pydantic pydantic_core annotated_types typing_inspection
        typing_extensions zarr numcodecs imagecodecs asciitree fasteners deprecated wrapt
        pytest pluggy iniconfig pygments packaging zstandard lz4)
specs=()
for name in "${WHEELS[@]}"; do
  specs+=("$name==$("$PY" -c "import importlib.metadata as m, sys; print(m.version(sys.argv[1]))" "$name")")
done
rm -rf .dev/whl && mkdir -p .dev/whl
# The GPU machine's Python is 3.12 on x86-64 Linux; --no-deps: exactly this list, nothing it would pull in.
"$PY" -m pip download -q --only-binary=:all: --no-deps --python-version 3.12 --implementation cp --abi cp312 \
  --platform manylinux_2_28_x86_64 --platform manylinux_2_17_x86_64 --platform any -d .dev/whl "${specs[@]}"
echo "wheels: $(ls .dev/whl | wc -l) files, $(du -sh .dev/whl | cut -f1) in .dev/whl"

# The machine's NVIDIA driver brings EGL's vendor library but not the loaders (without them the job's EGL probe
# failed there on 2026-12-13; with them it rendered on an H100 on 2026-12-23). amd64 packages, whatever this host.
rm -rf .dev/gl && mkdir -p .dev/gl /tmp/umi-apt-amd64/partial
apt_amd64=(-oAPT::Architecture=amd64 -oAPT::Architectures=amd64 -oDir::State::Lists=/tmp/umi-apt-amd64)
apt-get -q "${apt_amd64[@]}" update > /dev/null
(cd .dev/gl && apt-get -q "${apt_amd64[@]}" download libvulkan1 libegl1 libglvnd0 libopengl0 libgl1 libglx0 \
  libgles2 > /dev/null)
echo "GL loaders: $(ls .dev/gl | wc -l) packages, $(du -sh .dev/gl | cut -f1) in .dev/gl"

demos=1 init=""
while [ $# -gt 0 ]; do
  case "$1" in
    --no-demos) demos=0 ;;
    --init) init="$2"; shift ;;
    *) echo "unknown option $1 (use --no-demos, --init CKPT)" >&2; exit 2 ;;
  esac
  shift
done
if [ "$demos" = 1 ]; then
  rm -rf .dev/demos .dev/dpart* && mkdir -p .dev/demos
  # Version-3 tosses (4.7-6.2 s) held at their rest pose to 8 s, so that "done" is in the data (docs/policy.md,
  # fifth try): 154.5 MB at commit 9500b34; with each toss's object in view (the scene's prop) since abe2796.
  .venv/bin/umi policy demos -o .dev/demos/toss96_64.zarr.zip --kind toss --count 64 --image-px 96 --workers 2 \
    --duration 8
  split -b 40M -d -a 1 .dev/demos/toss96_64.zarr.zip .dev/demos/dpart.
  parts=(.dev/demos/dpart.*)
  for f in "${parts[@]}"; do k="${f##*.}"; mkdir -p ".dev/dpart$k" && mv "$f" ".dev/dpart$k/"; done
  last=$(( ${#parts[@]} - 1 ))
  [ -z "$init" ] || cp "$init" ".dev/dpart$last/init.ckpt"
  echo "demonstrations: .dev/demos/toss96_64.zarr.zip ($(du -sh .dev/demos/toss96_64.zarr.zip | cut -f1)) in" \
       "${#parts[@]} parts. The calls, back to back:"
  echo "  carry [\".dev/whl\"]: python3 -m pip install -q --no-index --no-deps --no-compile --target /tmp/site2 .dev/whl/*.whl"
  for k in $(seq 0 $(( last - 1 ))); do
    echo "  carry [\".dev/dpart$k\"]: mkdir -p /tmp/demos && cp .dev/dpart$k/dpart.$k /tmp/demos/"
  done
  echo "  carry [\".dev/dpart$last\"]: cp .dev/dpart$last/dpart.$last /tmp/demos/ && cat /tmp/demos/dpart.* >" \
       "/tmp/demos/toss96_64.zarr.zip && export PYTHONPATH=/tmp/site2 && source tools/device/setup.sh && python" \
       "tools/device/policy_train_job.py --demos /tmp/demos/toss96_64.zarr.zip --encoder small_cnn --down-dims" \
       "64,128,256 --lr 1e-3 --minutes M --load-workers 12 --return-checkpoint" \
       "${init:+--init-from .dev/dpart$last/init.ckpt }> \$OUT/ptrain.txt 2>&1"
fi
