//! Generates the Rust types of the ROS 1 messages the bridge speaks from the definitions shipped in `ros_msgs/`,
//! so the bridge builds without a ROS installation and its MD5 sums are those of the definitions.

use std::path::PathBuf;

fn main() {
    let manifest_dir =
        PathBuf::from(std::env::var("CARGO_MANIFEST_DIR").expect("cargo sets CARGO_MANIFEST_DIR"));
    let messages = manifest_dir.join("ros_msgs");
    let (source, dependencies) =
        roslibrust_codegen::find_and_generate_ros_messages_without_ros_package_path(vec![
            messages.clone(),
        ])
        .unwrap_or_else(|e| {
            panic!(
                "cannot generate ROS message types from {}: {e}",
                messages.display()
            )
        });
    let out =
        PathBuf::from(std::env::var("OUT_DIR").expect("cargo sets OUT_DIR")).join("ros_msgs.rs");
    std::fs::write(&out, source.to_string())
        .unwrap_or_else(|e| panic!("cannot write {}: {e}", out.display()));
    println!("cargo:rerun-if-changed={}", messages.display());
    for path in dependencies {
        println!("cargo:rerun-if-changed={}", path.display());
    }
}
