//! The operating-system plumbing of a pipeline process, kept out of the domain crate: real-time scheduling for
//! the processes that answer within a control step, and the width of the terminal a progress bar is drawn on.
//!
//! Real-time scheduling. A process woken by an iceoryx2 event waits for a core until the scheduler preempts what
//! runs there. On a busy machine the default scheduler (EEVDF, fair to everyone) often lets the running task
//! finish its slice, which puts milliseconds into the tail of an observation-to-action round trip (`actor-proc
//! bench-roundtrip` measures it beside busy processes). `SCHED_FIFO` preempts at once. It is what robots'
//! control stacks use, and it needs a privilege (CAP_SYS_NICE, or an `rtprio` limit such as `ulimit -r 10`), so
//! it is opt-in: `pipeline.realtime_priority` (0, the default: off). In lockstep the sim and the actor block while
//! the learner updates, so a real-time priority cannot starve it; free-running they would step flat out, so the
//! config refuses the key there. The learner, which computes all the time, never asks for one.

use std::os::fd::{AsRawFd, BorrowedFd};

use shared::config::MAX_REALTIME_PRIORITY;

/// Runs the calling thread under SCHED_FIFO at `priority`; 0 does nothing. The error says what to change when
/// the system refuses. The flag SCHED_RESET_ON_FORK gives every thread and process it starts afterwards the
/// default scheduler back: only this thread is real-time.
pub fn request_realtime_priority(priority: u8) -> Result<(), String> {
    request(priority, false)
}

/// As [`request_realtime_priority`], but the threads (and processes) the calling thread starts afterwards
/// inherit SCHED_FIFO: for a process whose every thread is on the latency path, its libraries' threads included.
pub fn request_realtime_priority_inherited(priority: u8) -> Result<(), String> {
    request(priority, true)
}

fn request(priority: u8, inherited: bool) -> Result<(), String> {
    if priority == 0 {
        return Ok(());
    }
    if priority > MAX_REALTIME_PRIORITY {
        return Err(format!(
            "pipeline.realtime_priority = {priority}: use 1..={MAX_REALTIME_PRIORITY} (or 0 for the default scheduler)"
        ));
    }
    imp::set_fifo(priority, inherited)
}

/// The 1-minute load average, for benchmarks to print beside their figures; None where /proc has none.
pub fn load_average() -> Option<f64> {
    std::fs::read_to_string("/proc/loadavg")
        .ok()?
        .split_whitespace()
        .next()?
        .parse()
        .ok()
}

/// What [`request_realtime_priority`] gave, for a process's start-up line.
pub fn describe(priority: u8) -> String {
    if priority == 0 {
        "default scheduler".into()
    } else {
        format!("SCHED_FIFO priority {priority}")
    }
}

/// The columns of the terminal on `fd` (`TIOCGWINSZ`), None when `fd` is no terminal or does not say; what
/// `shared::console` asks at every redraw of its bar, so that a resized terminal is followed.
pub fn terminal_width(fd: BorrowedFd<'_>) -> Option<usize> {
    let mut size = libc::winsize {
        ws_row: 0,
        ws_col: 0,
        ws_xpixel: 0,
        ws_ypixel: 0,
    };
    // SAFETY: TIOCGWINSZ writes one winsize into the struct passed.
    let ok = unsafe { libc::ioctl(fd.as_raw_fd(), libc::TIOCGWINSZ, &mut size) } == 0;
    (ok && size.ws_col > 0).then_some(size.ws_col as usize)
}

#[cfg(target_os = "linux")]
mod imp {
    pub fn set_fifo(priority: u8, inherited: bool) -> Result<(), String> {
        let param = libc::sched_param {
            sched_priority: i32::from(priority),
        };
        let policy = if inherited {
            libc::SCHED_FIFO
        } else {
            libc::SCHED_FIFO | libc::SCHED_RESET_ON_FORK
        };
        // SAFETY: `param` is a valid sched_param; pid 0 is the calling thread.
        let rc = unsafe { libc::sched_setscheduler(0, policy, &param) };
        if rc == 0 {
            return Ok(());
        }
        let err = std::io::Error::last_os_error();
        Err(match err.raw_os_error() {
            Some(libc::EPERM) => format!(
                "SCHED_FIFO priority {priority} was refused ({err}): allow it with `ulimit -r {priority}` (an rtprio \
                 limit in /etc/security/limits.conf) or CAP_SYS_NICE, or set pipeline.realtime_priority = 0"
            ),
            _ => format!("SCHED_FIFO priority {priority} failed: {err}"),
        })
    }
}

#[cfg(not(target_os = "linux"))]
mod imp {
    pub fn set_fifo(priority: u8, _inherited: bool) -> Result<(), String> {
        Err(format!(
            "pipeline.realtime_priority = {priority}: real-time scheduling is only supported on Linux; set it to 0"
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn zero_is_the_default_scheduler_and_out_of_range_priorities_are_named() {
        assert!(request_realtime_priority(0).is_ok());
        let err = request_realtime_priority(90).unwrap_err();
        assert!(
            err.contains("realtime_priority = 90") && err.contains("1..=49"),
            "{err}"
        );
    }

    #[test]
    fn a_priority_is_granted_or_refused_with_what_to_change() {
        // Its own thread, so the test harness keeps the default scheduler.
        let result = std::thread::spawn(|| request_realtime_priority(5))
            .join()
            .unwrap();
        if let Err(why) = result {
            assert!(why.contains("ulimit -r") || why.contains("failed"), "{why}");
        }
    }
}
