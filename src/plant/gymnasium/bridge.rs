//! The Gymnasium plant: the plant's ends of the four services, and the [`Plant`] on top.

use super::messages::{GymReply, GymRequest, RequestKind, MAX_ACTION, STATUS_OK};
use super::process::BridgeProcess;
use super::{check_same_spaces, GymError, GymErrorKind, GymSpaces, GymnasiumConfig};
use crate::plant::{Plant, PlantError, PlantSpec};
use iceoryx2::node::{Node, NodeBuilder};
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::{ServiceName, SignalHandlingMode};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

// The thread-safe variant: a plant is `Send` (the stack moves it into its control thread).
type Svc = iceoryx2::service::ipc_threadsafe::Service;

/// How long one wait for the reply's wake-up lasts before the plant checks the bridge is alive.
const LIVENESS_POLL: Duration = Duration::from_millis(100);

/// Distinguishes the services of several plants in one process.
static NEXT_CHANNEL: AtomicU64 = AtomicU64::new(0);

/// The plant's ends of the request, reply and wake-up services (it creates them).
struct Channel {
    // Kept alive: the services exist while the node does.
    _node: Node<Svc>,
    requests: Publisher<Svc, GymRequest, ()>,
    replies: Subscriber<Svc, GymReply, ()>,
    request_ready: Notifier<Svc>,
    reply_ready: Listener<Svc>,
    base: String,
}

fn ipc_error(what: &str, e: impl std::fmt::Debug) -> GymError {
    GymError::new(
        GymErrorKind::Protocol,
        format!("gymnasium plant: {what}: {e:?}"),
    )
}

impl Channel {
    fn create() -> Result<Self, GymError> {
        let base = format!(
            "pvi/gym/{}-{}",
            std::process::id(),
            NEXT_CHANNEL.fetch_add(1, Ordering::Relaxed)
        );
        let node = NodeBuilder::new()
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<Svc>()
            .map_err(|e| ipc_error("cannot create an iceoryx2 node", e))?;
        let name = |suffix: &str| {
            ServiceName::new(&format!("{base}/{suffix}"))
                .map_err(|e| ipc_error("invalid service name", e))
        };
        let requests = node
            .service_builder(&name("request")?)
            .publish_subscribe::<GymRequest>()
            .history_size(0)
            .subscriber_max_buffer_size(4)
            .create()
            .map_err(|e| ipc_error("cannot create the request service", e))?
            .publisher_builder()
            .create()
            .map_err(|e| ipc_error("cannot create the request publisher", e))?;
        let replies = node
            .service_builder(&name("reply")?)
            .publish_subscribe::<GymReply>()
            .history_size(0)
            .subscriber_max_buffer_size(4)
            .create()
            .map_err(|e| ipc_error("cannot create the reply service", e))?
            .subscriber_builder()
            .create()
            .map_err(|e| ipc_error("cannot create the reply subscriber", e))?;
        let request_ready = node
            .service_builder(&name("request-ready")?)
            .event()
            .create()
            .map_err(|e| ipc_error("cannot create the request wake-up", e))?
            .notifier_builder()
            .create()
            .map_err(|e| ipc_error("cannot create the request notifier", e))?;
        let reply_ready = node
            .service_builder(&name("reply-ready")?)
            .event()
            .create()
            .map_err(|e| ipc_error("cannot create the reply wake-up", e))?
            .listener_builder()
            .create()
            .map_err(|e| ipc_error("cannot create the reply listener", e))?;
        Ok(Self {
            _node: node,
            requests,
            replies,
            request_ready,
            reply_ready,
            base,
        })
    }

    fn send(&self, request: GymRequest) -> Result<(), GymError> {
        self.requests
            .send_copy(request)
            .map_err(|e| ipc_error("cannot send a request", e))?;
        self.request_ready
            .notify()
            .map_err(|e| ipc_error("cannot wake the bridge", e))?;
        Ok(())
    }

    /// The reply numbered `seq` if one has arrived (older ones are dropped).
    fn try_reply(&self, seq: u64) -> Result<Option<GymReply>, GymError> {
        loop {
            match self.replies.receive() {
                Ok(Some(sample)) => {
                    if sample.payload().seq == seq {
                        return Ok(Some(*sample.payload()));
                    }
                }
                Ok(None) => return Ok(None),
                Err(e) => return Err(ipc_error("cannot receive a reply", e)),
            }
        }
    }
}

/// Creates the plant's services, starts a bridge serving on them and returns its spaces, which
/// must equal `expected` where given.
fn start_bridge(
    config: &GymnasiumConfig,
    expected: Option<&GymSpaces>,
) -> Result<(Channel, BridgeProcess, GymSpaces), GymError> {
    let channel = Channel::create()?;
    let mut bridge = BridgeProcess::spawn(config, Some(&channel.base))?;
    let spaces = bridge.handshake(config.start_timeout())?;
    if let Some(expected) = expected {
        check_same_spaces(expected, &spaces)?;
    }
    Ok((channel, bridge, spaces))
}

/// A Gymnasium environment behind its Python bridge, as a plant.
pub struct GymnasiumPlant {
    config: GymnasiumConfig,
    spec: PlantSpec,
    spaces: GymSpaces,
    channel: Channel,
    bridge: BridgeProcess,
    seq: u64,
    /// The seed of the next reset, taken by the first one.
    first_seed: Option<u64>,
    action: [f64; MAX_ACTION],
    observation: [f64; super::messages::MAX_OBS],
    last_reward: Option<f64>,
    safe: Vec<f64>,
}

impl GymnasiumPlant {
    /// Starts the bridge for `config` and checks the environment against the spaces the config
    /// recorded (when it has them). The run's first reset is seeded with
    /// `config.seed + run_seed`. `tick_seconds` is the plant's control period.
    pub fn new(
        config: GymnasiumConfig,
        run_seed: u64,
        tick_seconds: f64,
    ) -> Result<Self, GymError> {
        let (channel, bridge, spaces) = start_bridge(&config, config.spaces.as_ref())?;
        let (action_lo, action_hi) = spaces.action.finite_bounds().map_err(|i| {
            GymError::new(
                GymErrorKind::BadAction,
                format!(
                    "the action space of \"{}\" is unbounded in entry {i}: PVI searches a bounded Box",
                    config.env
                ),
            )
        })?;
        let safe = action_lo
            .iter()
            .zip(&action_hi)
            .map(|(l, h)| 0.0f64.clamp(*l, *h))
            .collect();
        let spec = PlantSpec {
            state_dim: spaces.observation.dim,
            action_dim: spaces.action.dim,
            action_lo,
            action_hi,
            tick_seconds,
            self_paced: false,
            state_names: (0..spaces.observation.dim)
                .map(|i| format!("obs{i}"))
                .collect(),
        };
        let first_seed = Some(config.seed.wrapping_add(run_seed));
        Ok(Self {
            config,
            spec,
            spaces,
            channel,
            bridge,
            seq: 0,
            first_seed,
            action: [0.0; MAX_ACTION],
            observation: [0.0; super::messages::MAX_OBS],
            last_reward: None,
            safe,
        })
    }

    /// The environment's spaces, as its bridge reported them.
    pub fn spaces(&self) -> &GymSpaces {
        &self.spaces
    }

    /// The bridge's process id.
    pub fn bridge_pid(&self) -> u32 {
        self.bridge.pid()
    }

    /// Sends `request` and waits for its reply, checking that the bridge lives.
    fn exchange(&mut self, mut request: GymRequest) -> Result<GymReply, PlantError> {
        self.seq += 1;
        request.seq = self.seq;
        self.channel.send(request)?;
        let deadline = Instant::now() + self.config.step_timeout();
        loop {
            if let Some(reply) = self.channel.try_reply(self.seq)? {
                return self.accept(reply);
            }
            if let Some(status) = self.bridge.exited() {
                // The bridge is gone: there is no environment left to apply anything to.
                return Err(PlantError::Unavailable(format!(
                    "the gymnasium bridge (pid {}, env \"{}\") died: {status}{}",
                    self.bridge.pid(),
                    self.config.env,
                    self.bridge.stderr_suffix()
                )));
            }
            let now = Instant::now();
            if now >= deadline {
                return Err(PlantError::Unavailable(format!(
                    "the gymnasium bridge (pid {}, env \"{}\") did not answer within \
                     plant.gymnasium.step_timeout_s = {} s",
                    self.bridge.pid(),
                    self.config.env,
                    self.config.step_timeout_s
                )));
            }
            let wait = (deadline - now).min(LIVENESS_POLL);
            self.channel
                .reply_ready
                .timed_wait(|_| {}, wait)
                .map_err(|e| ipc_error("cannot wait for the bridge", e))?;
        }
    }

    /// Takes a reply's observation, or turns its error into the plant's.
    fn accept(&mut self, reply: GymReply) -> Result<GymReply, PlantError> {
        if reply.status != STATUS_OK {
            return Err(PlantError::Backend(format!(
                "gymnasium env \"{}\": {}",
                self.config.env,
                reply.message()
            )));
        }
        let obs = reply.observation();
        if obs.len() != self.spec.state_dim {
            return Err(PlantError::Backend(format!(
                "gymnasium env \"{}\" returned an observation of {} entries, its space has {}",
                self.config.env,
                obs.len(),
                self.spec.state_dim
            )));
        }
        if let Some(i) = obs.iter().position(|v| !v.is_finite()) {
            return Err(PlantError::Backend(format!(
                "gymnasium env \"{}\" returned a non-finite observation: entry {i} is {}",
                self.config.env, obs[i]
            )));
        }
        self.observation[..obs.len()].copy_from_slice(obs);
        Ok(reply)
    }

    /// Replaces a dead or frozen bridge with a new one (same environment, unseeded resets).
    fn restart(&mut self) -> Result<(), GymError> {
        self.bridge.kill();
        let (channel, bridge, _) = start_bridge(&self.config, Some(&self.spaces))?;
        self.channel = channel;
        self.bridge = bridge;
        self.seq = 0;
        Ok(())
    }
}

impl Plant for GymnasiumPlant {
    fn spec(&self) -> &PlantSpec {
        &self.spec
    }

    fn reset(&mut self) -> Result<(), PlantError> {
        let mut request = GymRequest::new(0, RequestKind::Reset);
        if let Some(seed) = self.first_seed.take() {
            request.seed = seed;
            request.has_seed = 1;
        }
        self.action = [0.0; MAX_ACTION];
        self.action[..self.safe.len()].copy_from_slice(&self.safe);
        self.last_reward = None;
        self.exchange(request).map(|_| ())
    }

    fn apply(&mut self, action: &[f64]) -> Result<(), PlantError> {
        if action.len() != self.spec.action_dim {
            return Err(PlantError::InvalidAction(format!(
                "{} entries, the environment's action space has {}",
                action.len(),
                self.spec.action_dim
            )));
        }
        if let Some(i) = action.iter().position(|a| !a.is_finite()) {
            return Err(PlantError::InvalidAction(format!(
                "entry {i} is {}",
                action[i]
            )));
        }
        for (i, a) in action.iter().enumerate() {
            self.action[i] = a.clamp(self.spec.action_lo[i], self.spec.action_hi[i]);
        }
        Ok(())
    }

    fn tick(&mut self) -> Result<(), PlantError> {
        let mut request = GymRequest::new(0, RequestKind::Step);
        request.action_len = self.spec.action_dim as u32;
        request.action = self.action;
        let reply = self.exchange(request)?;
        self.last_reward = Some(reply.reward);
        Ok(())
    }

    fn observe(&mut self, out: &mut [f64]) -> Result<(), PlantError> {
        let n = self.spec.state_dim;
        if out.len() != n {
            return Err(PlantError::Backend(format!(
                "observe: buffer of {} entries for an observation of {n}",
                out.len()
            )));
        }
        out.copy_from_slice(&self.observation[..n]);
        Ok(())
    }

    fn env_reward(&self) -> Option<f64> {
        self.last_reward
    }

    fn wait_available(&mut self, stop: &AtomicBool) -> Result<Duration, PlantError> {
        let start = Instant::now();
        if stop.load(Ordering::Relaxed) {
            return Err(PlantError::Backend("stopped".into()));
        }
        eprintln!(
            "gymnasium plant: restarting the bridge for \"{}\"",
            self.config.env
        );
        self.restart()?;
        Ok(start.elapsed())
    }

    fn unavailable_words(&self) -> crate::plant::UnavailableWords {
        crate::plant::UnavailableWords {
            subject: "the gymnasium bridge",
            on_return: "a new bridge serves the environment",
        }
    }

    fn safe_action(&self, out: &mut [f64]) {
        for (o, s) in out.iter_mut().zip(&self.safe) {
            *o = *s;
        }
    }
}

impl Drop for GymnasiumPlant {
    fn drop(&mut self) {
        if self.bridge.exited().is_none() {
            self.seq += 1;
            let _ = self
                .channel
                .send(GymRequest::new(self.seq, RequestKind::Close));
            self.bridge.reap();
        }
    }
}
