# Exports the variables through which the Rust tests find the external tools
# (tests/common/external.rs). Source it from bash after .ci/install-tools:
#
#   source .ci/env.sh && cargo test
#
# A tool that is not installed is left unset, so the helpers report it clearly.

_rigtransfer_root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)

export CARGO_TERM_COLOR=never

if command -v blender >/dev/null 2>&1; then
  RIGTRANSFER_BLENDER=$(command -v blender)
  export RIGTRANSFER_BLENDER
fi

if [ -f "$_rigtransfer_root/tests/tools/validate_gltf.mjs" ]; then
  export RIGTRANSFER_GLTF_VALIDATOR="$_rigtransfer_root/tests/tools/validate_gltf.mjs"
fi

# The python3 first on PATH is the one .ci/install-tools gave numpy and pygltflib.
if command -v python3 >/dev/null 2>&1; then
  RIGTRANSFER_PYTHON=$(python3 -c 'import sys; print(sys.executable)')
  export RIGTRANSFER_PYTHON
fi

unset _rigtransfer_root
