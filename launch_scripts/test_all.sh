#!/usr/bin/env bash
# Runs every test of grasp_pose_gen: the Rust unit and integration tests, then the rclpy end-to-end
# suite (tests/python) against the node. Sets everything up first (venv with the PyPI ROS 2 Jazzy
# wheels, grasp_pose_msgs typesupport, release build); a second run only re-runs the tests.
#
#   launch_scripts/test_all.sh            # everything
#   launch_scripts/test_all.sh --rust     # Rust tests only
#   launch_scripts/test_all.sh --python   # rclpy suite only
set -euo pipefail
repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$repo"
run_rust=1 run_python=1
case "${1:-}" in
  --rust) run_python=0 ;;
  --python) run_rust=0 ;;
  "") ;;
  *) echo "test_all.sh: unknown argument '$1' (expected --rust or --python)" >&2; exit 2 ;;
esac

step() { echo "=== $* ($(date +%H:%M:%S))" >&2; }

if [ "$run_python" = 1 ]; then
  step "Python/ROS 2 environment"
  launch_scripts/setup_env.sh
fi

# The patched RustDDS the build uses must be the 0.15.1 release plus third_party/patches/rustdds
# and nothing else (third_party/README.md); and RustDDS's own unit tests with the patches.
step "third_party/rustdds = release + patches"
launch_scripts/check_third_party.sh $([ "$run_rust" = 1 ] && echo --unit-tests)

step "cargo build --release"
cargo build --release --locked --bins

if [ "$run_rust" = 1 ]; then
  # Formatting as rustfmt.toml sets it, checked before anything is built.
  if cargo fmt --version >/dev/null 2>&1; then
    step "cargo fmt --check"
    cargo fmt --all --check
  else
    echo "test_all.sh: no rustfmt in this toolchain: formatting unchecked (rustup component add rustfmt)" >&2
  fi
  step "Rust tests"
  cargo test --release --locked
  # Lints, as errors: where this toolchain has clippy (rustup component add clippy).
  if cargo clippy --version >/dev/null 2>&1; then
    step "cargo clippy --all-targets"
    cargo clippy --release --locked --all-targets -- -D warnings
  else
    echo "test_all.sh: no clippy in this toolchain: lints skipped (rustup component add clippy)" >&2
  fi
  # Nothing x86-only may leak out of cfg: check the crate for an aarch64 robot where this machine
  # can (the target and a cross C++ compiler for plotters' font code). Elsewhere the portable
  # kernel, which aarch64 runs, is still exercised by its unit tests and the golden bag.
  if rustup target list --installed 2>/dev/null | grep -qx aarch64-unknown-linux-gnu \
      && command -v aarch64-linux-gnu-g++ >/dev/null; then
    step "cargo check --target aarch64-unknown-linux-gnu"
    RUST_FONTCONFIG_DLOPEN=1 CXX_aarch64_unknown_linux_gnu=aarch64-linux-gnu-g++ \
      CC_aarch64_unknown_linux_gnu=aarch64-linux-gnu-gcc \
      cargo check --locked --release --all-targets --target aarch64-unknown-linux-gnu
  else
    echo "test_all.sh: no aarch64 target or aarch64-linux-gnu-g++ here: aarch64 check skipped" \
      "(rustup target add aarch64-unknown-linux-gnu; apt install g++-aarch64-linux-gnu)" >&2
  fi
fi

if [ "$run_python" = 1 ]; then
  step "rclpy suite (tests/python)"
  # shellcheck disable=SC1091
  source install/setup_env.bash
  set +e
  # -rs: a skipped test says why (the two-host test where namespaces or nft are missing)
  python -m pytest -q -rs tests/python
  status=$?
  set -e
  # pytest's 5 means no test ran: a broken suite, not a pass
  if [ "$status" = 5 ]; then echo "test_all.sh: pytest collected no tests" >&2; exit 1; fi
  [ "$status" = 0 ] || exit "$status"
fi
step "all tests passed"
