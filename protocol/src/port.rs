//! The ends of a stream: an [`Outlet`] sends (loans a sample, lets the caller write it in place, sends and
//! notifies), an [`Inlet`] receives (and is what a `WaitSet` sleeps on); and the bundle of ports each process
//! opens, so that every process opens its services alike and in an order that loses nothing.

use core::fmt::Debug;
use core::time::Duration;

use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::port::{BackpressureAction, BackpressureInfo, SendError};
use iceoryx2::prelude::*;
use iceoryx2::sample::Sample;
use iceoryx2::sample_mut::SampleMut;
use iceoryx2::service::port_factory::{
    event as event_service, publish_subscribe as pubsub_service,
};

use crate::PROTOCOL_VERSION;
use crate::error::{ProtocolError, ipc_error};
use crate::node::RunNode;
use crate::payload::{
    ActionRecord, BatchHeader, ControlRecord, FinishedEpisodeRecord, ObservationKind,
    ObservationRecordMut, Record, RecordKind, RecordShape, Seal, TransitionKind,
    TransitionRecordMut, VersionedHeader, WeightsHeader,
};
use crate::qos::{Stream, event_ids};

impl RunNode {
    /// The sending end of `stream` for records of type `P` (`[T]` for batches). `initial_len` is the slice length
    /// the sender expects (envs per batch; the words of a full batch on the observation and transition streams,
    /// [`ProtocolConfig::observation_batch_words`](crate::ProtocolConfig::observation_batch_words); the
    /// parameter count), so its shared memory is sized once.
    pub fn outlet<T, H>(
        &self,
        stream: Stream,
        initial_len: usize,
    ) -> Result<Outlet<T, H>, ProtocolError>
    where
        T: Record,
        H: VersionedHeader + Seal<T>,
    {
        self.sim_outlet(stream, 0, initial_len)
    }

    /// Like [`RunNode::outlet`], on sim `sim_id`'s service of a per-sim stream (the actions).
    pub fn sim_outlet<T, H>(
        &self,
        stream: Stream,
        sim_id: u32,
        initial_len: usize,
    ) -> Result<Outlet<T, H>, ProtocolError>
    where
        T: Record,
        H: VersionedHeader + Seal<T>,
    {
        let name = self.sim_service_name(stream, sim_id);
        let data = self.open_data_service::<T, H>(stream, &name)?;
        let events = self.open_event_service(&name)?;
        let send_timeout = self.config().send_timeout();
        let publisher = data
            .publisher_builder()
            .initial_max_slice_len(initial_len.max(1))
            .allocation_strategy(AllocationStrategy::PowerOfTwo)
            .set_backpressure_handler(move |info: &BackpressureInfo| {
                if info.elapsed_time < send_timeout {
                    BackpressureAction::Retry
                } else {
                    BackpressureAction::DiscardDataAndFail
                }
            })
            .create()
            .map_err(|e| ipc_error(format!("cannot create a publisher on {name:?}"), e))?;
        let notifier = events
            .notifier_builder()
            .default_event_id(EventId::new(event_ids::SAMPLE_SENT))
            .create()
            .map_err(|e| ipc_error(format!("cannot create a notifier on {name:?}"), e))?;
        Ok(Outlet {
            name,
            protocol_version: self.protocol_version(),
            shape: self.config().shape(),
            publisher,
            notifier,
            data,
            events,
            lossless: !stream.qos(self.config()).safe_overflow,
            send_timeout,
        })
    }

    /// The receiving end of `stream`.
    pub fn inlet<T, H>(&self, stream: Stream) -> Result<Inlet<T, H>, ProtocolError>
    where
        T: Record,
        H: VersionedHeader,
    {
        self.sim_inlet(stream, 0)
    }

    /// Like [`RunNode::inlet`], on sim `sim_id`'s service of a per-sim stream (the actions).
    pub fn sim_inlet<T, H>(&self, stream: Stream, sim_id: u32) -> Result<Inlet<T, H>, ProtocolError>
    where
        T: Record,
        H: VersionedHeader,
    {
        let name = self.sim_service_name(stream, sim_id);
        let data = self.open_data_service::<T, H>(stream, &name)?;
        let events = self.open_event_service(&name)?;
        let subscriber = data
            .subscriber_builder()
            .create()
            .map_err(|e| ipc_error(format!("cannot create a subscriber on {name:?}"), e))?;
        let listener = events
            .listener_builder()
            .create()
            .map_err(|e| ipc_error(format!("cannot create a listener on {name:?}"), e))?;
        Ok(Inlet {
            name,
            protocol_version: self.protocol_version(),
            shape: self.config().shape(),
            subscriber,
            listener,
            data,
            _events: events,
        })
    }
}

/// The sending end of a stream: a publisher of `[T]` slices with header `H`, and the notifier that wakes receivers.
pub struct Outlet<T: Record, H: VersionedHeader + Seal<T>> {
    name: String,
    protocol_version: u32,
    shape: RecordShape,
    publisher: Publisher<ipc::Service, [T], H>,
    notifier: Notifier<ipc::Service>,
    data: pubsub_service::PortFactory<ipc::Service, [T], H>,
    events: event_service::PortFactory<ipc::Service>,
    /// The stream must not lose samples: a receiver whose queue stayed full is an error.
    lossless: bool,
    send_timeout: Duration,
}

impl<T: Record, H: VersionedHeader + Seal<T>> Outlet<T, H> {
    pub fn service_name(&self) -> &str {
        &self.name
    }

    /// The layout of the run's observation and transition records, for the views on a loaned payload.
    pub fn shape(&self) -> RecordShape {
        self.shape
    }

    /// Receivers attached to the stream that can also be woken (both their subscriber and their listener exist):
    /// a sample sent before then may sleep unnoticed until the receiver's next deadline.
    pub fn receivers(&self) -> usize {
        let subscribers = self.data.dynamic_config().number_of_subscribers();
        subscribers.min(self.events.dynamic_config().number_of_listeners())
    }

    /// Loans `len` records, lets `fill` write them and the header in place, sends and notifies.
    /// Returns how many receivers got the sample.
    pub fn send_with<F>(&self, len: usize, header: H, fill: F) -> Result<usize, ProtocolError>
    where
        F: FnOnce(&mut [T]),
    {
        let mut sample = self.loan(len, header)?;
        fill(sample.payload_mut());
        self.send(sample)
    }

    /// Loans `len` default records with `header` set; write them, then [`Outlet::send`].
    pub fn loan(
        &self,
        len: usize,
        header: H,
    ) -> Result<SampleMut<ipc::Service, [T], H>, ProtocolError> {
        debug_assert_eq!(
            header.protocol_version(),
            PROTOCOL_VERSION,
            "headers are built with the current version"
        );
        let mut sample = self
            .publisher
            .loan_slice_uninit(len)
            .map_err(|e| ipc_error(format!("cannot loan {len} records on {:?}", self.name), e))?;
        *sample.user_header_mut() = self.stamp(header);
        Ok(sample.write_from_fn(|_| T::default()))
    }

    /// Copies `records` into a loaned sample, sends and notifies.
    pub fn send_copy(&self, header: H, records: &[T]) -> Result<usize, ProtocolError> {
        let mut sample = self
            .publisher
            .loan_slice_uninit(records.len())
            .map_err(|e| {
                ipc_error(
                    format!("cannot loan {} records on {:?}", records.len(), self.name),
                    e,
                )
            })?;
        *sample.user_header_mut() = self.stamp(header);
        self.send(sample.write_from_slice(records))
    }

    /// Sends a filled sample and wakes the receivers; the header's integrity field is filled here, after the
    /// payload was written.
    pub fn send(
        &self,
        mut sample: SampleMut<ipc::Service, [T], H>,
    ) -> Result<usize, ProtocolError> {
        let mut header = *sample.user_header();
        header.seal(sample.payload());
        *sample.user_header_mut() = header;
        let attached = self.data.dynamic_config().number_of_subscribers();
        let stalled = || ProtocolError::ReceiverStalled {
            service: self.name.clone(),
            attached,
            waited_ms: self.send_timeout.as_millis() as u64,
        };
        let delivered = match sample.send() {
            Ok(delivered) => delivered,
            Err(SendError::UnableToDeliver) => return Err(stalled()),
            Err(e) => return Err(ipc_error(format!("cannot send on {:?}", self.name), e)),
        };
        // A receiver that never looked at its queue is skipped without the wait: only the count shows it.
        if self.lossless && delivered < attached {
            return Err(stalled());
        }
        self.notifier
            .notify()
            .map_err(|e| ipc_error(format!("cannot notify on {:?}", self.name), e))?;
        Ok(delivered)
    }

    /// Ids of the receivers attached now (dead ones count until cleaned up).
    pub fn receiver_ids(&self) -> Vec<u128> {
        let mut ids = Vec::new();
        self.data.dynamic_config().list_subscribers(|details| {
            ids.push(details.subscriber_id.value());
            CallbackProgression::Continue
        });
        ids.sort_unstable();
        ids
    }

    /// Waits (setup only: it polls) until at least `count` receivers can be woken; false after `timeout`.
    pub fn wait_for_receivers(&self, count: usize, timeout: Duration) -> bool {
        let deadline = std::time::Instant::now() + timeout;
        while self.receivers() < count {
            if std::time::Instant::now() >= deadline {
                return false;
            }
            std::thread::sleep(Duration::from_millis(2));
        }
        true
    }

    /// Hands the history (weights, control) to receivers that attached since the last send. iceoryx2 delivers
    /// history only when the publisher updates its connections, so a sender of a history stream calls this in
    /// its loop; every send does it too.
    pub fn deliver_history(&self) -> Result<(), ProtocolError> {
        self.publisher.update_connections().map_err(|e| {
            ipc_error(
                format!("cannot update the connections of {:?}", self.name),
                e,
            )
        })
    }

    fn stamp(&self, header: H) -> H {
        // The header follows the node's version, so a node speaking another version (tests) is consistent.
        header.with_version(self.protocol_version)
    }
}

/// The observation and transition streams, whose records are laid out by the outlet's [`RecordShape`].
impl Outlet<u32, BatchHeader> {
    /// Loans `count` observation records, lets `fill(i, record)` write record `i` in place, sends and notifies.
    pub fn send_observations<F>(&self, count: usize, header: BatchHeader, fill: F) -> SendResult
    where
        F: FnMut(usize, ObservationRecordMut<'_>),
    {
        self.send_records::<ObservationKind, F>(count, header, fill)
    }

    /// Loans `count` transition records, lets `fill(i, record)` write record `i` in place, sends and notifies.
    pub fn send_transitions<F>(&self, count: usize, header: BatchHeader, fill: F) -> SendResult
    where
        F: FnMut(usize, TransitionRecordMut<'_>),
    {
        self.send_records::<TransitionKind, F>(count, header, fill)
    }

    /// Loans `count` records of kind `K`, lets `fill(i, record)` write record `i` in place, sends and notifies.
    pub fn send_records<K, F>(&self, count: usize, header: BatchHeader, mut fill: F) -> SendResult
    where
        K: RecordKind,
        F: FnMut(usize, K::Mut<'_>),
    {
        let shape = self.shape;
        self.send_with(count * K::words(shape), header, |words| {
            for (i, record) in shape.records_mut::<K>(words).enumerate() {
                fill(i, record);
            }
        })
    }
}

/// How many receivers got a sample, or why it was not sent.
pub type SendResult = Result<usize, ProtocolError>;

/// What happened on a stream's event service since the last look.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct StreamEvents {
    pub samples_sent: bool,
    pub peers_attached: u32,
    pub peers_detached: u32,
    pub peers_died: u32,
}

/// The receiving end of a stream; attach it to a `WaitSet` (it is the listener's file descriptor).
pub struct Inlet<T: Record, H: VersionedHeader> {
    name: String,
    protocol_version: u32,
    shape: RecordShape,
    subscriber: Subscriber<ipc::Service, [T], H>,
    listener: Listener<ipc::Service>,
    data: pubsub_service::PortFactory<ipc::Service, [T], H>,
    _events: event_service::PortFactory<ipc::Service>,
}

impl<T: Record, H: VersionedHeader> Debug for Inlet<T, H> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Inlet").field("name", &self.name).finish()
    }
}

impl<T: Record, H: VersionedHeader> FileDescriptorBased for Inlet<T, H> {
    fn file_descriptor(&self) -> &FileDescriptor {
        self.listener.file_descriptor()
    }
}

impl<T: Record, H: VersionedHeader> SynchronousMultiplexing for Inlet<T, H> {}

impl<T: Record, H: VersionedHeader> Inlet<T, H> {
    pub fn service_name(&self) -> &str {
        &self.name
    }

    /// The layout of the run's observation and transition records, for the views on a received payload.
    pub fn shape(&self) -> RecordShape {
        self.shape
    }

    /// Senders currently attached to the stream (dead ones count until cleaned up).
    pub fn senders(&self) -> usize {
        self.data.dynamic_config().number_of_publishers()
    }

    /// Consumes the pending events without blocking.
    pub fn take_events(&self) -> Result<StreamEvents, ProtocolError> {
        let mut events = StreamEvents::default();
        self.listener
            .try_wait(|activation| match activation.id.as_value() {
                event_ids::SAMPLE_SENT => events.samples_sent = true,
                event_ids::PEER_ATTACHED => events.peers_attached += 1,
                event_ids::PEER_DETACHED => events.peers_detached += 1,
                event_ids::PEER_DIED => events.peers_died += 1,
                _ => {}
            })
            .map_err(|e| ipc_error(format!("cannot read events of {:?}", self.name), e))?;
        Ok(events)
    }

    /// Blocks up to `timeout` for events, then consumes them (for simple single-stream loops).
    ///
    /// The listener's own timed wait rests on its socket's receive timeout, which the kernel counts in scheduler
    /// ticks: on a 100 Hz kernel a 1 ms wait took 4-11 ms and a 12.5 ms one 24 ms, which made every deadline of the
    /// pipeline that late. So the wait is a `ppoll` on the listener's file descriptor (a high-resolution timer),
    /// and the events are then taken without blocking. A signal ends the wait early with whatever events came:
    /// it is a reason for the caller's loop to look at [`crate::signals::stop_requested`], not an error (a Ctrl-Z
    /// and `fg` interrupt a wait too).
    pub fn wait_events(&self, timeout: Duration) -> Result<StreamEvents, ProtocolError> {
        // Safety: the descriptor is the listener's, open as long as `self` is.
        let fd = unsafe { self.listener.file_descriptor().native_handle() };
        let mut readable = libc::pollfd {
            fd,
            events: libc::POLLIN,
            revents: 0,
        };
        let limit = libc::timespec {
            tv_sec: timeout.as_secs() as libc::time_t,
            tv_nsec: timeout.subsec_nanos() as libc::c_long,
        };
        // Safety: one valid pollfd, a valid timespec, no signal mask.
        let polled = unsafe { libc::ppoll(&mut readable, 1, &limit, core::ptr::null()) };
        if polled < 0 {
            let error = std::io::Error::last_os_error();
            if error.kind() != std::io::ErrorKind::Interrupted {
                return Err(ipc_error(format!("cannot wait on events of {:?}", self.name), error));
            }
        }
        self.take_events()
    }

    /// The next sample, read in place; a sample of another protocol version is refused.
    pub fn receive(&self) -> Result<Option<Sample<ipc::Service, [T], H>>, ProtocolError> {
        let sample = self
            .subscriber
            .receive()
            .map_err(|e| ipc_error(format!("cannot receive on {:?}", self.name), e))?;
        if let Some(sample) = &sample {
            let theirs = sample.user_header().protocol_version();
            if theirs != self.protocol_version {
                return Err(ProtocolError::SampleVersionMismatch {
                    service: self.name.clone(),
                    ours: self.protocol_version,
                    theirs,
                });
            }
        }
        Ok(sample)
    }

    /// The next sample, sleeping on the stream's event for at most `timeout` (None: nothing came in time, or a stop
    /// was asked for).
    pub fn receive_within(
        &self,
        timeout: Duration,
    ) -> Result<Option<Sample<ipc::Service, [T], H>>, ProtocolError> {
        let deadline = std::time::Instant::now() + timeout;
        loop {
            if let Some(sample) = self.receive()? {
                return Ok(Some(sample));
            }
            let left = deadline.saturating_duration_since(std::time::Instant::now());
            if left.is_zero() || crate::signals::stop_requested().is_some() {
                return Ok(None);
            }
            self.wait_events(left)?;
        }
    }

    /// Drops every queued sample but the newest (weights, control).
    pub fn receive_newest(&self) -> Result<Option<Sample<ipc::Service, [T], H>>, ProtocolError> {
        let mut newest = None;
        while let Some(sample) = self.receive()? {
            newest = Some(sample);
        }
        Ok(newest)
    }
}

/// Observations of one step for every env of a batch, as words laid out by [`RecordShape`].
pub type ObservationOutlet = Outlet<u32, BatchHeader>;
pub type ObservationInlet = Inlet<u32, BatchHeader>;
pub type ActionOutlet = Outlet<ActionRecord, BatchHeader>;
pub type ActionInlet = Inlet<ActionRecord, BatchHeader>;
/// Transitions as words laid out by [`RecordShape`].
pub type TransitionOutlet = Outlet<u32, BatchHeader>;
pub type TransitionInlet = Inlet<u32, BatchHeader>;
pub type EpisodeOutlet = Outlet<FinishedEpisodeRecord, BatchHeader>;
pub type EpisodeInlet = Inlet<FinishedEpisodeRecord, BatchHeader>;
pub type ControlOutlet = Outlet<ControlRecord, BatchHeader>;
pub type ControlInlet = Inlet<ControlRecord, BatchHeader>;
pub type WeightsOutlet = Outlet<f32, WeightsHeader>;
pub type WeightsInlet = Inlet<f32, WeightsHeader>;

/// The actor's ports: observations in, actions out (one outlet per sim), weights in.
pub struct ActorPorts {
    pub observations: ObservationInlet,
    pub actions: ActionOutlets,
    pub weights: WeightsInlet,
}

impl ActorPorts {
    /// Sim 0's actions outlet is opened at once, so a single sim (or the bridge) finds it when it attaches.
    pub fn open(node: &RunNode) -> Result<Self, ProtocolError> {
        let mut actions = ActionOutlets::new(node.config().num_envs);
        actions.get(node, 0)?;
        Ok(Self {
            observations: node.inlet(Stream::Observations)?,
            actions,
            weights: node.inlet(Stream::Weights)?,
        })
    }
}

/// The actor's outlets on the per-sim actions services, opened when a sim's first observations arrive.
pub struct ActionOutlets {
    num_envs: usize,
    outlets: std::collections::BTreeMap<u32, ActionOutlet>,
}

impl ActionOutlets {
    pub fn new(num_envs: usize) -> Self {
        Self {
            num_envs,
            outlets: Default::default(),
        }
    }

    /// The outlet answering sim `sim_id`.
    pub fn get(&mut self, node: &RunNode, sim_id: u32) -> Result<&ActionOutlet, ProtocolError> {
        if !self.outlets.contains_key(&sim_id) {
            let outlet = node.sim_outlet(Stream::Actions, sim_id, self.num_envs)?;
            self.outlets.insert(sim_id, outlet);
        }
        Ok(&self.outlets[&sim_id])
    }
}

/// The sim's ports, opened control first: a learner that sees the sim's transitions sender attach hands its
/// newest budget to the control subscriber, which must exist by then.
pub struct SimPorts {
    pub control: ControlInlet,
    pub weights: WeightsInlet,
    pub actions: ActionInlet,
    pub observations: ObservationOutlet,
    pub transitions: TransitionOutlet,
    pub episodes: EpisodeOutlet,
}

impl SimPorts {
    pub fn open(node: &RunNode, sim_id: u32) -> Result<Self, ProtocolError> {
        let config = node.config();
        Ok(Self {
            control: node.inlet(Stream::Control)?,
            weights: node.inlet(Stream::Weights)?,
            actions: node.sim_inlet(Stream::Actions, sim_id)?,
            observations: node.outlet(Stream::Observations, config.observation_batch_words())?,
            transitions: node.outlet(Stream::Transitions, config.transition_batch_words())?,
            episodes: node.outlet(Stream::Episodes, config.num_envs)?,
        })
    }
}

/// The ports of a process that takes the sim's place for the actor (an evaluation, the robot bridge, a
/// benchmark): observations out, sim 0's actions in. The actions are opened first, so that no answer can come
/// before its receiver exists.
pub struct StepPorts {
    pub observations: ObservationOutlet,
    pub actions: ActionInlet,
}

impl StepPorts {
    /// The observation batches hold the node's `num_envs` records.
    pub fn open(node: &RunNode) -> Result<Self, ProtocolError> {
        let actions = node.inlet(Stream::Actions)?;
        Ok(Self {
            observations: node.outlet(
                Stream::Observations,
                node.config().observation_batch_words(),
            )?,
            actions,
        })
    }
}

/// The learner's ports: transitions and episodes in; weights and control out.
pub struct LearnerPorts {
    pub transitions: TransitionInlet,
    pub episodes: EpisodeInlet,
    pub weights: WeightsOutlet,
    pub control: ControlOutlet,
}

impl LearnerPorts {
    /// `weights_len`: the policy's parameter count; `num_sims`: the records of a control sample.
    pub fn open(
        node: &RunNode,
        weights_len: usize,
        num_sims: usize,
    ) -> Result<Self, ProtocolError> {
        Ok(Self {
            transitions: node.inlet(Stream::Transitions)?,
            episodes: node.inlet(Stream::Episodes)?,
            weights: node.outlet(Stream::Weights, weights_len)?,
            control: node.outlet(Stream::Control, num_sims)?,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::*;
    use core::time::Duration;

    /// A sim's and an actor's node on `run` and the observation stream between them. Bind the four in this
    /// order, so that the ports are dropped before the nodes.
    fn observation_stream(
        run: &RunName,
        config: &ProtocolConfig,
    ) -> (RunNode, RunNode, ObservationInlet, ObservationOutlet) {
        let sim = RunNode::open(run, Role::Sim, config).unwrap();
        let actor = RunNode::open(run, Role::Actor, config).unwrap();
        let inlet = actor.inlet(Stream::Observations).unwrap();
        let outlet = sim
            .outlet(Stream::Observations, config.observation_batch_words())
            .unwrap();
        (sim, actor, inlet, outlet)
    }

    #[test]
    fn a_batch_round_trips_in_process_and_leaves_no_files() {
        let run = crate::naming::unique_run("rt");
        {
            let config = ProtocolConfig {
                num_envs: 3,
                ..ProtocolConfig::default()
            };
            let (_sim, _actor, inlet, outlet) = observation_stream(&run, &config);
            assert_eq!(outlet.receivers(), 1);
            let observation_len = config.observation_len;
            let sent = outlet
                .send_observations(3, BatchHeader::new(42), |i, mut r| {
                    let mut observation = vec![0.0; observation_len];
                    observation[0] = i as f32;
                    r.write(i as u32, 7, &observation);
                })
                .unwrap();
            assert_eq!(sent, 1);
            let events = inlet.wait_events(Duration::from_secs(1)).unwrap();
            assert!(events.samples_sent);
            let sample = inlet.receive().unwrap().expect("one sample");
            assert_eq!(sample.user_header().seq, 42);
            let batch = inlet.shape().observations(sample.payload());
            assert_eq!(batch.len(), 3);
            let third = batch.iter().nth(2).unwrap();
            assert_eq!((third.env_id(), third.step()), (2, 7));
            assert_eq!(third.observation().next(), Some(2.0));
            assert!(inlet.receive().unwrap().is_none());
        }
        crate::node::assert_no_files_left(&run);
    }

    extern "C" fn ignore_signal(_: libc::c_int) {}

    #[test]
    fn a_signal_ends_a_wait_early_without_an_error() {
        // SIGURG: caught here by a no-op handler without SA_RESTART, so the wait sees EINTR, as a Ctrl-C or a
        // Ctrl-Z and `fg` make it see; nothing else in the process uses it.
        unsafe {
            let mut action: libc::sigaction = core::mem::zeroed();
            action.sa_sigaction = ignore_signal as *const () as usize;
            assert_eq!(libc::sigaction(libc::SIGURG, &action, core::ptr::null_mut()), 0);
        }
        let run = crate::naming::unique_run("intr");
        {
            let config = ProtocolConfig::default();
            let (_sim, _actor, inlet, _outlet) = observation_stream(&run, &config);
            inlet.take_events().unwrap(); // the outlet's attachment, so that the wait below blocks
            let waiter = unsafe { libc::pthread_self() };
            let interrupter = std::thread::spawn(move || {
                std::thread::sleep(Duration::from_millis(50));
                unsafe { libc::pthread_kill(waiter, libc::SIGURG) };
            });
            let started = std::time::Instant::now();
            let events = inlet.wait_events(Duration::from_secs(5));
            let waited = started.elapsed();
            interrupter.join().unwrap();
            assert!(events.is_ok(), "an interrupted wait is not an error: {events:?}");
            assert!(waited >= Duration::from_millis(40), "the wait blocked until the signal: {waited:?}");
            assert!(waited < Duration::from_secs(4), "the signal ended the wait early: {waited:?}");
        }
        crate::node::assert_no_files_left(&run);
    }

    #[test]
    fn a_timed_wait_ends_at_its_deadline_not_at_the_next_scheduler_tick() {
        let run = crate::naming::unique_run("tick");
        {
            let config = ProtocolConfig::default();
            let (_sim, _actor, inlet, _outlet) = observation_stream(&run, &config);
            inlet.take_events().unwrap();
            let mut waited: Vec<Duration> = (0..7)
                .map(|_| {
                    let started = std::time::Instant::now();
                    assert!(inlet.receive_within(Duration::from_millis(1)).unwrap().is_none());
                    started.elapsed()
                })
                .collect();
            waited.sort();
            // The socket's receive timeout took 4-11 ms for such a wait (a scheduler tick or two).
            assert!(waited[0] >= Duration::from_millis(1), "{waited:?}");
            assert!(waited[3] < Duration::from_millis(3), "median of 1 ms waits: {waited:?}");
        }
        crate::node::assert_no_files_left(&run);
    }

    #[test]
    fn a_late_receiver_gets_only_the_newest_weights() {
        let run = crate::naming::unique_run("hist");
        {
            let config = ProtocolConfig::default();
            let learner = RunNode::open(&run, Role::Learner, &config).unwrap();
            let weights: WeightsOutlet = learner.outlet(Stream::Weights, 4).unwrap();
            for version in 1..=3u64 {
                let params = [version as f32; 4];
                weights
                    .send_copy(WeightsHeader::new(9, version, 10 * version), &params)
                    .unwrap();
            }
            let actor = RunNode::open(&run, Role::Actor, &config).unwrap();
            let inlet: WeightsInlet = actor.inlet(Stream::Weights).unwrap();
            assert!(
                inlet.receive_newest().unwrap().is_none(),
                "history waits for the publisher"
            );
            weights.deliver_history().unwrap();
            let sample = inlet.receive_newest().unwrap().expect("the history sample");
            assert_eq!(sample.user_header().version, 3);
            assert_eq!(sample.payload(), &[3.0; 4]);
            drop(sample);
            // Newer weights overwrite older ones the actor has not read yet: safe overflow on this stream.
            weights
                .send_copy(WeightsHeader::new(9, 4, 40), &[4.0; 4])
                .unwrap();
            weights
                .send_copy(WeightsHeader::new(9, 5, 50), &[5.0; 4])
                .unwrap();
            let sample = inlet.receive().unwrap().expect("newest");
            assert_eq!(sample.user_header().version, 5);
            assert!(inlet.receive().unwrap().is_none());
        }
        crate::node::assert_no_files_left(&run);
    }

    #[test]
    fn a_full_lossless_queue_fails_the_sender_instead_of_dropping() {
        let run = crate::naming::unique_run("full");
        {
            let config = ProtocolConfig {
                step_buffer: 2,
                send_timeout_ms: 50,
                ..ProtocolConfig::default()
            };
            let (_sim, _actor, inlet, outlet) = observation_stream(&run, &config);
            // A receiver that has looked once is connected; only then does the sender wait for it.
            assert!(inlet.receive().unwrap().is_none());
            let record = vec![0; outlet.shape().observation_words()];
            for seq in 0..2 {
                outlet.send_copy(BatchHeader::new(seq), &record).unwrap();
            }
            let err = outlet.send_copy(BatchHeader::new(2), &record).unwrap_err();
            let text = err.to_string();
            assert!(
                text.contains("maneuver/") && text.contains("50 ms"),
                "{text}"
            );
            // Nothing was overwritten: the first two batches are still there, in order.
            assert_eq!(inlet.receive().unwrap().unwrap().user_header().seq, 0);
            assert_eq!(inlet.receive().unwrap().unwrap().user_header().seq, 1);
            assert!(inlet.receive().unwrap().is_none());
        }
        crate::node::assert_no_files_left(&run);
    }
}
