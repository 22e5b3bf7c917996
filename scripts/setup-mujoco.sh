#!/usr/bin/env bash
# Fetches the MuJoCo 3.17.0 shared library that `wbwam-sim` links against (mujoco-rs 7.0.0 matches
# exactly this MuJoCo version). The library comes from PyPI's `mujoco==3.17.0` wheel, which is only
# unpacked: no Python is needed at run time. Result: .cache/mujoco/3.17.0/libmujoco.so{,.3.17.0}, the
# directory `.cargo/config.toml` names in MUJOCO_DYNAMIC_LINK_DIR; binaries find it through their rpath.
set -euo pipefail
cd "$(dirname "$0")/.."
version=3.17.0
wheel=mujoco-3.17.0-cp311-cp311-manylinux_2_27_x86_64.manylinux_2_28_x86_64.whl
sha256=d66928d86a2d1b601bbaa4dc11db50214d17d5301bb8afd84721313b67ff0874
dest=.cache/mujoco/$version
if [ -e "$dest/libmujoco.so" ]; then
  echo "MuJoCo $version already in $dest"
  exit 0
fi
[ "$(uname -sm)" = "Linux x86_64" ] || { echo "setup-mujoco: only Linux x86_64 is set up (got $(uname -sm))" >&2; exit 1; }
python3 -m pip --version >/dev/null 2>&1 || { echo "setup-mujoco: needs python3 with pip to download the wheel (e.g. apt-get install python3-pip)" >&2; exit 1; }
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
python3 -m pip download --quiet --no-deps --only-binary=:all: --platform manylinux_2_28_x86_64 \
  --python-version 3.11 --implementation cp --abi cp311 "mujoco==$version" -d "$tmp"
echo "$sha256  $tmp/$wheel" | sha256sum --check --quiet
python3 -m zipfile -e "$tmp/$wheel" "$tmp/unpacked" 2>/dev/null || (cd "$tmp" && unzip -q "$wheel" -d unpacked)
mkdir -p "$tmp/lib"
cp "$tmp/unpacked/mujoco/libmujoco.so.$version" "$tmp/lib/"
ln -s "libmujoco.so.$version" "$tmp/lib/libmujoco.so"
mkdir -p "$(dirname "$dest")"
# A leftover folder without the library (an interrupted older setup) is replaced, not filled.
rm -rf "$dest.partial" "$dest"
mv "$tmp/lib" "$dest.partial"
mv -T "$dest.partial" "$dest"
echo "MuJoCo $version in $dest"
