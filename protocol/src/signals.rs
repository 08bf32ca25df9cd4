//! How a pipeline process learns that it is asked to stop, and why it is not iceoryx2's own signal handling.
//!
//! iceoryx2 installs handlers for a dozen signals the first time anything asks it about one, and keeps only the
//! last signal seen, consumed by the first reader. That loses stops and breaks job control:
//! - a SIGINT followed by any other caught signal (a SIGCONT after a Ctrl-Z, say) is forgotten;
//! - it catches SIGTSTP, SIGTTIN and SIGTTOU, so Ctrl-Z does not suspend a process but wakes its wait, which the
//!   processes took for a stop;
//! - before the first question the process has whatever disposition it inherited: a shell script's background
//!   job ignores SIGINT, so a Ctrl-C in a process's first milliseconds was lost.
//!
//! So every binary calls [`install`] first thing in `main`. It lets iceoryx2 set its handlers at once, then
//! takes SIGINT and SIGTERM over with a handler that only records the first of them (sticky, read by every wait
//! loop through [`stop_requested`]), and gives the job-control signals back their default actions. Waits still
//! wake on a signal (iceoryx2's `WaitSetRunResult::Interrupt`), but a wake-up is only a reason to look at
//! [`stop_requested`]: a stop and continue also interrupts a wait on Linux (`man 7 signal`), and that must go
//! on as if nothing happened.

use std::sync::atomic::{AtomicI32, Ordering};
use std::time::Duration;

use iceoryx2::prelude::*;

/// The first SIGINT or SIGTERM received, 0 before.
static STOP: AtomicI32 = AtomicI32::new(0);

/// A signal that asked the process to stop.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct StopSignal(i32);

impl StopSignal {
    pub const INTERRUPT: StopSignal = StopSignal(libc::SIGINT);
    pub const TERMINATE: StopSignal = StopSignal(libc::SIGTERM);

    /// `SIGINT` or `SIGTERM`, for messages.
    pub fn name(self) -> &'static str {
        match self.0 {
            libc::SIGINT => "SIGINT",
            libc::SIGTERM => "SIGTERM",
            _ => "a signal",
        }
    }

    /// 128 + the signal's number, as a shell reports a command a signal ended (130 for SIGINT, 143 for
    /// SIGTERM): the status of a process that stopped on it before its work was done.
    pub fn exit_code(self) -> i32 {
        128 + self.0
    }
}

extern "C" fn record_stop(signal: libc::c_int) {
    // Only an atomic store: all a signal handler may do. The first stop wins.
    let _ = STOP.compare_exchange(0, signal, Ordering::SeqCst, Ordering::SeqCst);
}

/// Takes over SIGINT and SIGTERM and restores the default job control (see the module doc). Call it first
/// in `main`, before anything that waits or creates shared memory.
pub fn install() {
    // A WaitSet's wait asks iceoryx2 for a termination request before anything else, which sets its handlers;
    // with nothing attached it then returns an error, which is expected here.
    if let Ok(waitset) = WaitSetBuilder::new().create::<ipc::Service>() {
        let _ = waitset
            .wait_and_process_once_with_timeout(|_| CallbackProgression::Continue, Duration::ZERO);
    }
    set_action(libc::SIGINT, record_stop as extern "C" fn(libc::c_int) as libc::sighandler_t);
    set_action(libc::SIGTERM, record_stop as extern "C" fn(libc::c_int) as libc::sighandler_t);
    for signal in [libc::SIGTSTP, libc::SIGTTIN, libc::SIGTTOU, libc::SIGCONT] {
        set_action(signal, libc::SIG_DFL);
    }
}

/// The stop asked for, if one was: every wait loop looks here after each wake-up.
pub fn stop_requested() -> Option<StopSignal> {
    match STOP.load(Ordering::SeqCst) {
        0 => None,
        signal => Some(StopSignal(signal)),
    }
}

fn set_action(signal: libc::c_int, handler: libc::sighandler_t) {
    // SAFETY: a zeroed sigaction with an empty mask and a handler that only stores an atomic (or SIG_DFL) is
    // a valid argument; the previous action is not wanted.
    unsafe {
        let mut action: libc::sigaction = std::mem::zeroed();
        action.sa_sigaction = handler;
        // Interrupted file reads and writes go on by themselves; waits (epoll) still return on the signal.
        action.sa_flags = libc::SA_RESTART;
        libc::sigemptyset(&mut action.sa_mask);
        libc::sigaction(signal, &action, std::ptr::null_mut());
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_stop_signal_is_recorded_and_stays() {
        install();
        assert_eq!(stop_requested(), None);
        // SAFETY: raising a signal whose handler was just installed.
        unsafe { libc::raise(libc::SIGINT) };
        assert_eq!(stop_requested(), Some(StopSignal::INTERRUPT));
        // A later SIGTERM does not replace the first stop, and reading does not consume it.
        unsafe { libc::raise(libc::SIGTERM) };
        assert_eq!(stop_requested(), Some(StopSignal::INTERRUPT));
        assert_eq!(stop_requested().map(StopSignal::exit_code), Some(130));
    }
}
