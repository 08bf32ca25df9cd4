//! No code: this crate exists for its dependencies, which give every registry crate the same features in
//! every build of the workspace (see its Cargo.toml and `scripts/workspace-hack.py`).
