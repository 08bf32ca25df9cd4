//! The bridge's safety rules as a state machine over an injected clock, so every rule is tested with a fake one.
//!
//! While a goal is active the robot may move only if all of these hold: an action arrived within
//! `action_timeout` (2 control periods by default) of the previous one (or of the goal's start), the last action
//! and the last observation were finite, odometry and joint states (and the laser scan, when the observation has
//! one) are younger than `state_timeout`, and the actor is not known dead. Otherwise the verdict is
//! [`Verdict::Stop`] with the first failed rule, and the bridge commands zero speed at once. Every fault clears by
//! itself when its cause does: a fresh finite action (the actor is back), a finite observation, fresh state. Time
//! is a `Duration` since any fixed origin.

use std::time::Duration;

/// Why the robot must stand still.
#[derive(Clone, Debug, PartialEq)]
pub enum Fault {
    /// No action for longer than the timeout although observations were sent.
    NoAction { waited: Duration },
    /// No action for longer than the timeout because no control step happened: no odometry to step on.
    NoControlStep { waited: Duration },
    /// The last action had a NaN or infinite component.
    NonFiniteAction { detail: String },
    /// The last observation could not be built finite.
    NonFiniteObservation { detail: String },
    /// Odometry, joint states or the scan are too old (or never came); `what` names the stream.
    StaleState {
        what: String,
        age: Option<Duration>,
    },
    /// iceoryx2's dead-node detection found the actor dead.
    ActorDead { detail: String },
}

impl Fault {
    /// Whether two faults are the same rule (a change of rule is worth a log line, a change of age is not).
    pub fn same_rule(&self, other: &Fault) -> bool {
        std::mem::discriminant(self) == std::mem::discriminant(other)
    }
}

impl std::fmt::Display for Fault {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Fault::NoAction { waited } => write!(f, "no action for {:.1} ms", ms(*waited)),
            Fault::NoControlStep { waited } => write!(
                f,
                "no control step for {:.1} ms: no odometry to step on",
                ms(*waited)
            ),
            Fault::NonFiniteAction { detail } => write!(f, "non-finite action: {detail}"),
            Fault::NonFiniteObservation { detail } => write!(f, "non-finite observation: {detail}"),
            Fault::StaleState {
                what,
                age: Some(age),
            } => {
                write!(f, "stale robot state: {what} is {:.1} ms old", ms(*age))
            }
            Fault::StaleState { what, age: None } => {
                write!(f, "no robot state yet: no {what} received")
            }
            Fault::ActorDead { detail } => write!(f, "actor dead: {detail}"),
        }
    }
}

fn ms(d: Duration) -> f64 {
    d.as_secs_f64() * 1e3
}

/// What the robot may do now.
#[derive(Clone, Debug, PartialEq)]
pub enum Verdict {
    Drive,
    Stop(Fault),
}

/// A change of verdict, for the log and for the zero command.
#[derive(Clone, Debug, PartialEq)]
pub enum Transition {
    Stopped(Fault),
    Resumed,
}

/// The watchdog's limits.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Limits {
    pub action_timeout: Duration,
    pub state_timeout: Duration,
}

/// A stream of robot state that must stay fresh: its name for the log, and when it last brought good data.
#[derive(Clone, Debug)]
struct Freshness {
    what: String,
    at: Option<Duration>,
}

impl Freshness {
    fn new(what: &str) -> Self {
        Self {
            what: what.to_string(),
            at: None,
        }
    }
}

/// The safety state machine.
#[derive(Clone, Debug)]
pub struct Safety {
    limits: Limits,
    odometry: Freshness,
    joint_states: Freshness,
    /// The laser scan, watched once [`Safety::watch_scan`] says the observation needs it.
    scan: Option<Freshness>,
    /// When the active goal started, or None without a goal.
    armed_at: Option<Duration>,
    last_action_at: Option<Duration>,
    last_observation_at: Option<Duration>,
    action_fault: Option<String>,
    observation_fault: Option<String>,
    actor_dead: Option<String>,
    /// The verdict last reported by [`Safety::update`].
    reported: Verdict,
}

impl Safety {
    pub fn new(limits: Limits) -> Self {
        Self {
            limits,
            odometry: Freshness::new("odometry"),
            joint_states: Freshness::new("joint states"),
            scan: None,
            armed_at: None,
            last_action_at: None,
            last_observation_at: None,
            action_fault: None,
            observation_fault: None,
            actor_dead: None,
            reported: Verdict::Drive,
        }
    }

    pub fn limits(&self) -> Limits {
        self.limits
    }

    /// The observation has a range scan: scans, named `what` in the log, must stay fresh like odometry.
    pub fn watch_scan(&mut self, what: &str) {
        self.scan = Some(Freshness::new(what));
    }

    pub fn on_odometry(&mut self, now: Duration) {
        self.odometry.at = Some(now);
    }

    pub fn on_joint_states(&mut self, now: Duration) {
        self.joint_states.at = Some(now);
    }

    /// A good scan arrived (a faulty one is no scan: the staleness rule stops the robot if they persist).
    pub fn on_scan(&mut self, now: Duration) {
        if let Some(scan) = self.scan.as_mut() {
            scan.at = Some(now);
        }
    }

    fn state_streams(&self) -> impl Iterator<Item = &Freshness> {
        [&self.odometry, &self.joint_states].into_iter().chain(self.scan.as_ref())
    }

    /// A goal became active: actions are due from now on.
    pub fn arm(&mut self, now: Duration) {
        self.armed_at = Some(now);
        self.last_action_at = None;
        self.reported = Verdict::Drive;
    }

    /// No goal: nothing is due and the robot stands still anyway.
    pub fn disarm(&mut self) {
        self.armed_at = None;
        self.reported = Verdict::Drive;
    }

    pub fn armed(&self) -> bool {
        self.armed_at.is_some()
    }

    /// An action arrived. A non-finite one is a fault (returned, and latched until a finite one comes); a finite
    /// one proves the actor alive.
    pub fn on_action(&mut self, now: Duration, action: [f32; 2]) -> Result<(), Fault> {
        if let Some(i) = action.iter().position(|a| !a.is_finite()) {
            let detail = format!("{} = {}", shared::robot::ACTION_NAMES[i], action[i]);
            self.action_fault = Some(detail.clone());
            return Err(Fault::NonFiniteAction { detail });
        }
        self.action_fault = None;
        self.actor_dead = None;
        self.last_action_at = Some(now);
        Ok(())
    }

    /// An observation went to the actor: an answer is due.
    pub fn on_observation_sent(&mut self, now: Duration) {
        self.last_observation_at = Some(now);
    }

    /// The observation could not be built finite (latched until [`Safety::on_good_observation`]).
    pub fn on_bad_observation(&mut self, detail: String) {
        self.observation_fault = Some(detail);
    }

    pub fn on_good_observation(&mut self) {
        self.observation_fault = None;
    }

    /// Dead-node detection found the actor dead (latched until an action arrives).
    pub fn on_actor_dead(&mut self, detail: String) {
        self.actor_dead = Some(detail);
    }

    /// The verdict at `now`, by rule priority.
    pub fn verdict(&self, now: Duration) -> Verdict {
        if let Some(detail) = &self.actor_dead {
            return Verdict::Stop(Fault::ActorDead {
                detail: detail.clone(),
            });
        }
        if let Some(detail) = &self.action_fault {
            return Verdict::Stop(Fault::NonFiniteAction {
                detail: detail.clone(),
            });
        }
        for stream in self.state_streams() {
            let age = match stream.at {
                None => None,
                Some(at) if now.saturating_sub(at) > self.limits.state_timeout => Some(now.saturating_sub(at)),
                Some(_) => continue,
            };
            let what = stream.what.clone();
            return Verdict::Stop(Fault::StaleState { what, age });
        }
        if let Some(detail) = &self.observation_fault {
            return Verdict::Stop(Fault::NonFiniteObservation {
                detail: detail.clone(),
            });
        }
        if let Some(since) = self.action_due_since() {
            let waited = now.saturating_sub(since);
            if waited > self.limits.action_timeout {
                let asked = self.last_observation_at.is_some_and(|at| at >= since);
                return Verdict::Stop(if asked {
                    Fault::NoAction { waited }
                } else {
                    Fault::NoControlStep { waited }
                });
            }
        }
        Verdict::Drive
    }

    /// The verdict at `now`, and the transition if it changed since the last call (a stop for another rule is a
    /// transition too). Without a goal the verdict is always Drive: there is nothing to stop.
    pub fn update(&mut self, now: Duration) -> (Verdict, Option<Transition>) {
        let verdict = if self.armed() {
            self.verdict(now)
        } else {
            Verdict::Drive
        };
        let transition = match (&self.reported, &verdict) {
            (Verdict::Drive, Verdict::Stop(f)) => Some(Transition::Stopped(f.clone())),
            (Verdict::Stop(old), Verdict::Stop(new)) if !old.same_rule(new) => {
                Some(Transition::Stopped(new.clone()))
            }
            (Verdict::Stop(_), Verdict::Drive) => Some(Transition::Resumed),
            _ => None,
        };
        self.reported = verdict.clone();
        (verdict, transition)
    }

    /// The next instant at which a rule can fail without any input: the watchdog sleeps until then.
    pub fn next_deadline(&self) -> Option<Duration> {
        if !self.armed() {
            return None;
        }
        let state = self
            .state_streams()
            .filter_map(|stream| stream.at)
            .map(|at| at + self.limits.state_timeout)
            .min();
        let action = self
            .action_due_since()
            .map(|since| since + self.limits.action_timeout);
        [state, action].into_iter().flatten().min()
    }

    /// Since when an action has been due: the last action, or the start of the goal.
    fn action_due_since(&self) -> Option<Duration> {
        self.armed_at?;
        self.last_action_at.max(self.armed_at)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const PERIOD: Duration = Duration::from_millis(25);

    fn ms(v: u64) -> Duration {
        Duration::from_millis(v)
    }

    fn limits() -> Limits {
        Limits {
            action_timeout: 2 * PERIOD,
            state_timeout: ms(100),
        }
    }

    /// A safety machine with fresh state at `now` and a goal armed then.
    fn driving(now: Duration) -> Safety {
        let mut s = Safety::new(limits());
        s.on_odometry(now);
        s.on_joint_states(now);
        s.arm(now);
        assert_eq!(s.update(now), (Verdict::Drive, None));
        s
    }

    fn stopped_for(transition: Option<Transition>) -> Fault {
        match transition {
            Some(Transition::Stopped(f)) => f,
            other => panic!("expected a stop, got {other:?}"),
        }
    }

    #[test]
    fn actions_each_period_keep_driving() {
        let mut s = driving(ms(0));
        for k in 1..100u64 {
            let now = PERIOD * k as u32;
            s.on_odometry(now);
            s.on_joint_states(now);
            s.on_action(now, [0.5, -0.2]).unwrap();
            assert_eq!(s.update(now + ms(1)), (Verdict::Drive, None), "step {k}");
        }
    }

    #[test]
    fn no_action_for_two_periods_stops_and_an_action_resumes() {
        let mut s = driving(ms(0));
        s.on_action(ms(10), [1.0, 0.0]).unwrap();
        s.on_observation_sent(ms(35));
        // Exactly two periods after the last action still drives; a moment later it stops.
        s.on_odometry(ms(50));
        s.on_joint_states(ms(50));
        assert_eq!(s.update(ms(60)).1, None);
        assert_eq!(s.next_deadline(), Some(ms(60)));
        let fault = stopped_for(s.update(ms(61)).1);
        assert!(
            matches!(fault, Fault::NoAction { waited } if waited == ms(51)),
            "{fault:?}"
        );
        assert!(
            fault.to_string().contains("no action for 51.0 ms"),
            "{fault}"
        );
        // Still stopped: no new transition, no repeated log line.
        assert_eq!(s.update(ms(70)).1, None);
        assert!(matches!(s.update(ms(70)).0, Verdict::Stop(_)));
        s.on_action(ms(75), [0.0, 0.0]).unwrap();
        assert_eq!(
            s.update(ms(75)),
            (Verdict::Drive, Some(Transition::Resumed))
        );
    }

    #[test]
    fn the_first_action_is_due_within_the_timeout_of_the_goal() {
        let mut s = driving(ms(1000));
        s.on_observation_sent(ms(1000));
        assert_eq!(s.next_deadline(), Some(ms(1050)));
        assert_eq!(s.update(ms(1050)).1, None);
        assert!(matches!(
            stopped_for(s.update(ms(1051)).1),
            Fault::NoAction { .. }
        ));
    }

    #[test]
    fn a_non_finite_action_stops_at_once_until_a_finite_one() {
        let mut s = driving(ms(0));
        s.on_action(ms(5), [0.3, 0.3]).unwrap();
        let err = s.on_action(ms(10), [0.3, f32::NAN]).unwrap_err();
        assert!(err.to_string().contains("a1 (phi_c) = NaN"), "{err}");
        let fault = stopped_for(s.update(ms(10)).1);
        assert!(matches!(fault, Fault::NonFiniteAction { .. }));
        // An infinite a0 keeps it stopped, for the same rule: no new line.
        s.on_action(ms(20), [f32::INFINITY, 0.0]).unwrap_err();
        assert_eq!(s.update(ms(20)).1, None);
        s.on_action(ms(30), [0.1, 0.1]).unwrap();
        assert_eq!(s.update(ms(30)).1, Some(Transition::Resumed));
    }

    #[test]
    fn a_non_finite_observation_stops_until_a_finite_one() {
        let mut s = driving(ms(0));
        s.on_action(ms(1), [0.0, 0.0]).unwrap();
        s.on_bad_observation("observation value 12 (yaw) is not finite: NaN".into());
        let fault = stopped_for(s.update(ms(2)).1);
        assert!(fault.to_string().contains("yaw"), "{fault}");
        s.on_good_observation();
        assert_eq!(s.update(ms(3)).1, Some(Transition::Resumed));
    }

    #[test]
    fn stale_odometry_or_joint_states_stop_and_fresh_state_resumes() {
        let mut s = driving(ms(0));
        for k in 1..=8u64 {
            let now = PERIOD * k as u32;
            s.on_joint_states(now);
            s.on_action(now, [0.2, 0.0]).unwrap();
        }
        // Odometry last came at 0: 200 ms later it is stale although joints and actions are fresh.
        assert_eq!(s.next_deadline(), Some(ms(100)));
        let fault = stopped_for(s.update(ms(200)).1);
        assert_eq!(
            fault,
            Fault::StaleState {
                what: "odometry".into(),
                age: Some(ms(200))
            }
        );
        assert!(
            fault.to_string().contains("odometry is 200.0 ms old"),
            "{fault}"
        );
        s.on_odometry(ms(201));
        s.on_action(ms(201), [0.2, 0.0]).unwrap();
        assert_eq!(s.update(ms(201)).1, Some(Transition::Resumed));
        // Joint states now stale.
        let fault = stopped_for(s.update(ms(301)).1);
        assert!(
            matches!(fault, Fault::StaleState { ref what, .. } if what == "joint states"),
            "{fault:?}"
        );
    }

    #[test]
    fn a_watched_scan_missing_or_stale_stops_like_odometry_and_fresh_scans_resume() {
        let mut s = Safety::new(limits());
        s.watch_scan("scan on /scan");
        s.on_odometry(ms(0));
        s.on_joint_states(ms(0));
        s.arm(ms(0));
        let fault = stopped_for(s.update(ms(0)).1);
        assert_eq!(fault.to_string(), "no robot state yet: no scan on /scan received");
        s.on_scan(ms(10));
        s.on_action(ms(10), [0.2, 0.0]).unwrap();
        assert_eq!(s.update(ms(10)), (Verdict::Drive, Some(Transition::Resumed)));
        // Scans stop; odometry, joints and actions go on. The scan's deadline is the watchdog's.
        for k in 1..=4u64 {
            let now = ms(10) + PERIOD * k as u32;
            s.on_odometry(now);
            s.on_joint_states(now);
            s.on_action(now, [0.2, 0.0]).unwrap();
        }
        assert_eq!(s.next_deadline(), Some(ms(110)));
        assert_eq!(s.update(ms(110)).1, None);
        let fault = stopped_for(s.update(ms(111)).1);
        assert!(fault.to_string().contains("scan on /scan is 101.0 ms old"), "{fault}");
        s.on_scan(ms(125));
        s.on_action(ms(125), [0.2, 0.0]).unwrap();
        assert_eq!(s.update(ms(125)).1, Some(Transition::Resumed));
    }

    #[test]
    fn an_unwatched_scan_is_not_needed() {
        let mut s = driving(ms(0));
        s.on_scan(ms(0));
        s.on_action(ms(5), [0.0, 0.0]).unwrap();
        assert_eq!(s.update(ms(5)), (Verdict::Drive, None));
    }

    #[test]
    fn without_any_state_the_robot_never_drives() {
        let mut s = Safety::new(limits());
        s.arm(ms(0));
        s.on_action(ms(1), [0.1, 0.0]).unwrap();
        let fault = stopped_for(s.update(ms(1)).1);
        assert_eq!(
            fault.to_string(),
            "no robot state yet: no odometry received"
        );
    }

    #[test]
    fn a_dead_actor_stops_and_its_successor_resumes() {
        let mut s = driving(ms(0));
        s.on_action(ms(20), [0.5, 0.0]).unwrap();
        s.on_actor_dead("node actor-123 is dead".into());
        let fault = stopped_for(s.update(ms(21)).1);
        assert!(fault.to_string().contains("actor-123"), "{fault}");
        // A later timeout is the same stop, reported as its more precise cause: the dead actor.
        s.on_odometry(ms(100));
        s.on_joint_states(ms(100));
        assert_eq!(s.update(ms(100)).1, None);
        s.on_action(ms(110), [0.0, 0.0]).unwrap();
        assert_eq!(s.update(ms(110)).1, Some(Transition::Resumed));
    }

    #[test]
    fn a_change_of_cause_while_stopped_is_reported() {
        let mut s = driving(ms(0));
        s.on_action(ms(0), [0.5, 0.0]).unwrap();
        s.on_observation_sent(ms(25));
        assert!(matches!(
            stopped_for(s.update(ms(60)).1),
            Fault::NoAction { .. }
        ));
        s.on_actor_dead("node actor-9 is dead".into());
        assert!(matches!(
            stopped_for(s.update(ms(61)).1),
            Fault::ActorDead { .. }
        ));
    }

    #[test]
    fn without_observations_the_timeout_blames_the_missing_control_steps() {
        let mut s = driving(ms(0));
        s.on_observation_sent(ms(0));
        s.on_action(ms(1), [0.5, 0.0]).unwrap();
        // The odometry stops: no step, no observation, no action. The robot stops as fast as for a dead actor,
        // and the log says why.
        s.on_joint_states(ms(40));
        let fault = stopped_for(s.update(ms(52)).1);
        assert_eq!(fault, Fault::NoControlStep { waited: ms(51) });
        assert!(fault.to_string().contains("no odometry"), "{fault}");
    }

    #[test]
    fn without_a_goal_nothing_is_due() {
        let mut s = driving(ms(0));
        s.disarm();
        assert_eq!(s.next_deadline(), None);
        assert_eq!(s.update(ms(10_000)), (Verdict::Drive, None));
    }
}
