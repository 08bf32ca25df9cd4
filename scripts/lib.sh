# Sourced by the scripts. The one release build that they, the test suite and the README's commands share:
# the same packages and, through workspace-hack/, the same features of every dependency each time, so that no
# command rebuilds the dependencies that another built (tests/tests/build_once.rs checks it).
build_release() {
    cargo build --release --locked --workspace --bins
}
