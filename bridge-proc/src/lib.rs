//! The robot bridge: it takes the simulator's place for the actor and drives a real robot over ROS 1 or ROS 2.
//!
//! - [`config`]: the bridge's TOML configuration (the RR100's ROS interface as defaults, errors naming the key).
//! - [`robot_state`]: the observation rebuilt from odometry and joint states, in the frame where the goal was set.
//! - [`scan`]: the observation's range scan resampled from the robot's `sensor_msgs/LaserScan`.
//! - [`pacing`]: the 40 Hz control steps taken from the robot's odometry stamps.
//! - [`safety`]: the stop rules (late or non-finite action, non-finite observation, stale state, dead actor).
//! - [`command`]: the robot command of an applied centre command (twist or servo targets) and the stop command.
//! - [`robot_link`]: the robot side as the loop sees it, whichever ROS runs: its inputs and the command handle.
//! - [`ros1`]: the ROS 1 node (roslibrust) that feeds the loop and publishes its commands.
//! - [`ros2`]: the ROS 2 node (ros2-client on RustDDS) that does the same, with [`ros2_msgs`], its messages.
//! - [`control_loop`]: the loop that ties them to the actor's iceoryx2 services.

pub mod command;
pub mod config;
pub mod control_loop;
pub mod pacing;
pub mod robot_state;
pub mod robot_link;
pub mod ros1;
pub mod ros2;
pub mod ros2_msgs;
pub mod safety;
pub mod scan;
