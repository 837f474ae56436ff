#!/usr/bin/env bash
# Fetches MuJoCo 3.17.0 and Gymnasium 1.4.0's MuJoCo model files from PyPI into .cache/mujoco/
# (git-ignored; nothing of either is committed), for `cargo build -p csp-host --features mujoco`.
#
# Layout it makes (relative to the repository root):
#   .cache/mujoco/wheels/   the two wheels, as PyPI serves them (sha256-checked)
#   .cache/mujoco/lib/      libmujoco.so.3.17.0 and the symlink libmujoco.so -> libmujoco.so.3.17.0
#   .cache/mujoco/assets/   gymnasium/envs/mujoco/assets/*.xml (the v5 models reference no meshes)
#
# .cargo/config.toml points MUJOCO_DYNAMIC_LINK_DIR (mujoco-rs' build script) at .cache/mujoco/lib
# and CSP_MUJOCO_ASSETS (csp-host's build script) at .cache/mujoco/assets, both as absolute paths;
# csp-host's build script adds an rpath to .cache/mujoco/lib so the binaries find the library.
#
# Idempotent: a stamp file records what was extracted; an unchanged setup returns at once without
# touching the network.
#
# Usage: bash scripts/setup-mujoco.sh
set -euo pipefail

root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
dir="$root/.cache/mujoco"
python="${PYTHON:-python3}"

mujoco_version=3.17.0
gymnasium_version=1.4.0
# The wheels pip picks for CPython 3.11 on manylinux x86_64 (libmujoco.so is the same in every
# CPython build of the wheel; 3.11 only fixes which file is downloaded, so the hashes hold).
mujoco_wheel="mujoco-${mujoco_version}-cp311-cp311-manylinux_2_27_x86_64.manylinux_2_28_x86_64.whl"
mujoco_sha256=d66928d86a2d1b601bbaa4dc11db50214d17d5301bb8afd84721313b67ff0874
gymnasium_wheel="gymnasium-${gymnasium_version}-py3-none-any.whl"
gymnasium_sha256=1cb947c59e7c72d8eabb2c2274c00cd20948e69f8452a9ef4092223be24fdf0e

stamp="$dir/.setup.stamp"
stamp_text="mujoco $mujoco_version $mujoco_sha256
gymnasium $gymnasium_version $gymnasium_sha256"

if [[ -f "$stamp" ]] && [[ "$(cat "$stamp")" == "$stamp_text" ]] \
    && [[ -f "$dir/lib/libmujoco.so" ]] && [[ -f "$dir/assets/hopper.xml" ]]; then
    echo "MuJoCo $mujoco_version at $dir is up to date"
    exit 0
fi

case "$(uname -s)-$(uname -m)" in
    Linux-x86_64) ;;
    *) echo "setup-mujoco.sh: only Linux x86_64 is supported (got $(uname -s)-$(uname -m))" >&2
       exit 1 ;;
esac

mkdir -p "$dir/wheels"
fetch() { # wheel-file requirement sha256
    local file="$dir/wheels/$1"
    if [[ ! -f "$file" ]] || ! echo "$3  $file" | sha256sum --check --status; then
        rm -f "$file"
        "$python" -m pip download --disable-pip-version-check --quiet --no-deps \
            --only-binary=:all: --platform manylinux_2_28_x86_64 --python-version 3.11 \
            --implementation cp --dest "$dir/wheels" "$2"
    fi
    if ! echo "$3  $file" | sha256sum --check --status; then
        echo "setup-mujoco.sh: $file is missing or its sha256 is not $3" >&2
        exit 1
    fi
}
fetch "$mujoco_wheel" "mujoco==$mujoco_version" "$mujoco_sha256"
fetch "$gymnasium_wheel" "gymnasium==$gymnasium_version" "$gymnasium_sha256"

rm -rf "$dir/lib" "$dir/assets"
mkdir -p "$dir/lib" "$dir/assets"
"$python" - "$dir" "$mujoco_wheel" "$gymnasium_wheel" "$mujoco_version" <<'EOF'
import os, sys, zipfile
d, mj, gym, ver = sys.argv[1:]
lib = f"mujoco/libmujoco.so.{ver}"
with zipfile.ZipFile(os.path.join(d, "wheels", mj)) as z:
    with open(os.path.join(d, "lib", os.path.basename(lib)), "wb") as f:
        f.write(z.read(lib))
prefix = "gymnasium/envs/mujoco/assets/"
n = 0
with zipfile.ZipFile(os.path.join(d, "wheels", gym)) as z:
    for name in z.namelist():
        if name.startswith(prefix) and not name.endswith("/"):
            rel = name[len(prefix):]
            out = os.path.join(d, "assets", rel)
            os.makedirs(os.path.dirname(out), exist_ok=True)
            with open(out, "wb") as f:
                f.write(z.read(name))
            n += 1
print(f"extracted {lib} and {n} model files")
EOF
chmod 755 "$dir/lib/libmujoco.so.$mujoco_version"
ln -sfn "libmujoco.so.$mujoco_version" "$dir/lib/libmujoco.so"
printf '%s' "$stamp_text" > "$stamp"
echo "MuJoCo $mujoco_version ready: $dir/lib/libmujoco.so, models in $dir/assets"
