#!/usr/bin/env bash
# What the diffusion policy's GPU calls carry, made here in one command (docs/policy.md, "Training the toss policy
# there"): the cp312 wheels the GPU machine lacks, at the versions this project's .venv runs with, and the toss
# demonstrations rendered from the current scene, split to fit a call's 64 MiB carry. All of it under .dev/
# (git-ignored, so it travels only where a call names it):
#   .dev/whl/     diffusers and what it needs beyond the machine's torch/timm, the UMI dataset's zarr stack, pytest,
#                 mcap's compression packages
#   .dev/demosA/  .dev/demosB/   the two parts of toss96_64.zarr.zip (cat them back together there)
#   .dev/gl/      the GL loader packages (glvnd, EGL, Vulkan; 0.4 MB) that let MuJoCo render with EGL there:
#                 `for f in .dev/gl/*.deb; do dpkg -x $f /; done; ldconfig` at the start of each call carrying them
# Usage: bash tools/device/policy_carry.sh [--no-demos]   (needs `make venv` first; ~3 minutes on a 2-core VM)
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

if [ "${1:-}" != "--no-demos" ]; then
  rm -rf .dev/demos .dev/demosA .dev/demosB && mkdir -p .dev/demos .dev/demosA .dev/demosB
  .venv/bin/umi policy demos -o .dev/demos/toss96_64.zarr.zip --kind toss --count 64 --image-px 96 --workers 2
  split -b 55M -d .dev/demos/toss96_64.zarr.zip .dev/demos/dpart.
  mv .dev/demos/dpart.00 .dev/demosA/ && mv .dev/demos/dpart.01 .dev/demosB/
  [ ! -e .dev/demos/dpart.02 ] || { echo "the demonstrations need more than two 55 MB parts" >&2; exit 1; }
  echo "demonstrations: .dev/demos/toss96_64.zarr.zip ($(du -sh .dev/demos/toss96_64.zarr.zip | cut -f1)), parts" \
       "in .dev/demosA and .dev/demosB"
fi
