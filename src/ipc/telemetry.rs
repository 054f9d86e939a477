//! The plant's telemetry: one [`TelemetryTick`] per control tick on the publish-subscribe
//! service `<prefix>/plant/telemetry`, for the recorder and any other watcher.
//!
//! The control loop must neither allocate nor lock, and must never wait for a subscriber. An
//! iceoryx2 0.10 publisher allocates a reference-counted handle for every sample it loans (see
//! the module `ipc` documentation), so the plant's thread does not publish itself: it pushes
//! the tick into a bounded lock-free queue ([`crossbeam_queue::ArrayQueue`], allocated once) and
//! a thread of the publisher's own (with its own iceoryx2 node) drains the queue every
//! [`DRAIN_EVERY`] and sends the ticks. When nobody subscribes, the thread sends nothing (it
//! reads the subscriber count from the service's shared memory), so the plant's cost is the
//! push. A full queue (the thread starved for a whole buffer of ticks) drops the new tick and
//! counts it ([`TelemetryPublisher::dropped`]).
//!
//! The service has safe overflow: a subscriber that falls behind loses its oldest ticks, it
//! never holds the publisher up.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::Duration;

use crossbeam_queue::ArrayQueue;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::service::port_factory::PortFactory as _;

use super::config::IpcConfig;
use super::error::{Iceoryx2Error, IpcError};
use super::messages::TelemetryTick;
use super::services::{
    create_node, drain_valid, open_err, open_pubsub, port_err, send_err, service_name, IpcNode,
    ServiceNames,
};
use super::variant::Svc;

/// How often the publisher thread drains the queue.
pub const DRAIN_EVERY: Duration = Duration::from_millis(2);

/// The plant's end of the telemetry service: a queue the control loop pushes into and the
/// thread that publishes from it. The handle can be moved between threads.
pub struct TelemetryPublisher {
    queue: Arc<ArrayQueue<TelemetryTick>>,
    dropped: AtomicU64,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<Result<(), IpcError>>>,
    service: String,
}

impl std::fmt::Debug for TelemetryPublisher {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("TelemetryPublisher")
            .field("service", &self.service)
            .field("queued", &self.queue.len())
            .finish()
    }
}

impl TelemetryPublisher {
    /// Starts the publisher thread (iceoryx2 node `node_name`) for the stack of `config`; every
    /// subscriber, and the plant's queue, holds up to `buffer` ticks.
    pub fn new(config: &IpcConfig, node_name: &str, buffer: usize) -> Result<Self, IpcError> {
        let names = ServiceNames::new(&config.prefix)?;
        let buffer = buffer.max(1);
        let queue = Arc::new(ArrayQueue::new(buffer));
        let stop = Arc::new(AtomicBool::new(false));
        let service = names.telemetry.clone();
        let (ready_tx, ready_rx) = std::sync::mpsc::channel::<Result<(), IpcError>>();
        let thread = {
            let (queue, stop, node_name) = (Arc::clone(&queue), Arc::clone(&stop), node_name);
            let node_name = node_name.to_string();
            std::thread::Builder::new()
                .name("pvi-telemetry".into())
                .spawn(move || publish_loop(&node_name, &names, buffer, &queue, &stop, ready_tx))
                .map_err(|e| IpcError::CreatePort {
                    service: service.clone(),
                    port: "publisher thread",
                    source: Iceoryx2Error::system(e),
                })?
        };
        let mut this = Self {
            queue,
            dropped: AtomicU64::new(0),
            stop,
            thread: Some(thread),
            service,
        };
        match ready_rx.recv() {
            Ok(Ok(())) => Ok(this),
            Ok(Err(e)) => {
                let _ = this.finish();
                Err(e)
            }
            Err(_) => Err(this.finish().err().unwrap_or(IpcError::PublisherThread {
                service: this.service.clone(),
            })),
        }
    }

    /// Queues `tick` for publication: lock-free and allocation-free, never waits. Returns
    /// whether it was queued (a full queue drops it and counts it in [`Self::dropped`]).
    pub fn publish(&self, tick: &TelemetryTick) -> bool {
        let queued = self.queue.push(*tick).is_ok();
        if !queued {
            self.dropped.fetch_add(1, Ordering::Relaxed);
        }
        queued
    }

    /// Ticks dropped because the queue was full.
    pub fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }

    /// Publishes what is still queued and stops the thread; its error, if it failed.
    pub fn finish(&mut self) -> Result<(), IpcError> {
        self.stop.store(true, Ordering::Release);
        match self.thread.take() {
            Some(t) => t.join().map_err(|_| IpcError::PublisherThread {
                service: self.service.clone(),
            })?,
            None => Ok(()),
        }
    }
}

impl Drop for TelemetryPublisher {
    fn drop(&mut self) {
        let _ = self.finish();
    }
}

/// Opens (or creates) the telemetry service with the stack's QoS.
fn open_service(
    node: &iceoryx2::node::Node<Svc>,
    name: &str,
    buffer: usize,
) -> Result<
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<Svc, TelemetryTick, ()>,
    IpcError,
> {
    Ok(open_pubsub!(
        node,
        name,
        TelemetryTick,
        buffer = buffer,
        history = 0
    ))
}

/// The publisher thread: drains the queue every [`DRAIN_EVERY`] until `stop`, then once more.
fn publish_loop(
    node_name: &str,
    names: &ServiceNames,
    buffer: usize,
    queue: &ArrayQueue<TelemetryTick>,
    stop: &AtomicBool,
    ready: std::sync::mpsc::Sender<Result<(), IpcError>>,
) -> Result<(), IpcError> {
    let name = &names.telemetry;
    let setup = || -> Result<_, IpcError> {
        let node = create_node(node_name)?;
        let service = open_service(&node, name, buffer)?;
        let publisher = service
            .publisher_builder()
            .max_loaned_samples(1)
            .create()
            .map_err(|e| port_err(name, "publisher", e))?;
        Ok((node, service, publisher))
    };
    let (_node, service, publisher) = match setup() {
        Ok(ports) => {
            let _ = ready.send(Ok(()));
            ports
        }
        Err(e) => {
            let _ = ready.send(Err(e));
            return Ok(());
        }
    };
    loop {
        let last = stop.load(Ordering::Acquire);
        if service.dynamic_config().number_of_subscribers() == 0 {
            while queue.pop().is_some() {}
        } else {
            while let Some(tick) = queue.pop() {
                publisher.send_copy(tick).map_err(|e| send_err(name, e))?;
            }
        }
        if last {
            return Ok(());
        }
        std::thread::sleep(DRAIN_EVERY);
    }
}

/// A watcher's end of the telemetry service (the recorder's): the plant's ticks, oldest first.
pub struct TelemetrySubscriber {
    sub: Subscriber<Svc, TelemetryTick, ()>,
    service: String,
}

impl std::fmt::Debug for TelemetrySubscriber {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("TelemetrySubscriber")
            .field("service", &self.service)
            .finish()
    }
}

impl TelemetrySubscriber {
    /// Subscribes on `node` with a queue of `buffer` ticks (past it the oldest are lost).
    pub fn new(node: &IpcNode, buffer: usize) -> Result<Self, IpcError> {
        let name = &node.names().telemetry;
        let buffer = buffer.max(1);
        let sub = open_service(node.node(), name, buffer)?
            .subscriber_builder()
            .buffer_size(buffer)
            .create()
            .map_err(|e| port_err(name, "subscriber", e))?;
        Ok(Self {
            sub,
            service: name.clone(),
        })
    }

    /// Appends every queued valid tick to `out`; returns (appended, invalid and skipped).
    pub fn drain(&self, out: &mut Vec<TelemetryTick>) -> Result<(usize, usize), IpcError> {
        drain_valid(&self.sub, &self.service, |t| t.validate().is_ok(), out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ipc::messages::TickSource;
    use std::time::Instant;

    #[test]
    fn ticks_reach_a_subscriber_in_order_even_after_the_publisher_left_and_none_go_to_nobody() {
        let prefix = format!("pvi-telemetry-test/{}", std::process::id());
        let config = IpcConfig::with_prefix(prefix);
        let mut publisher = TelemetryPublisher::new(&config, "telemetry-pub", 64).unwrap();
        let tick = |n: u32| {
            let mut t =
                TelemetryTick::new(&[f64::from(n)], &[0.0], &[1.0], TickSource::Policy).unwrap();
            t.tick = n;
            t
        };
        // Nobody listens: queued, then discarded by the thread.
        assert!(publisher.publish(&tick(0)));
        while !publisher.queue.is_empty() {
            std::thread::sleep(DRAIN_EVERY);
        }
        let node = IpcNode::new(&config, "telemetry-sub").unwrap();
        let sub = TelemetrySubscriber::new(&node, 64).unwrap();
        for n in 1..=10 {
            assert!(publisher.publish(&tick(n)));
        }
        // The plant stops (its publisher and node go) before the subscriber looked: the ticks
        // sent are still delivered.
        publisher.finish().unwrap();
        let mut got = Vec::new();
        let until = Instant::now() + Duration::from_secs(5);
        while got.len() < 10 && Instant::now() < until {
            sub.drain(&mut got).unwrap();
            std::thread::sleep(DRAIN_EVERY);
        }
        let ticks: Vec<u32> = got.iter().map(|t| t.tick).collect();
        assert_eq!(ticks, (1..=10).collect::<Vec<_>>());
        assert_eq!(publisher.dropped(), 0);
    }

    #[test]
    fn a_subscriber_that_falls_behind_loses_its_oldest_ticks_and_holds_nothing_up() {
        let prefix = format!("pvi-telemetry-slow/{}", std::process::id());
        let config = IpcConfig::with_prefix(prefix);
        let mut publisher = TelemetryPublisher::new(&config, "slow-pub", 16).unwrap();
        let node = IpcNode::new(&config, "slow-sub").unwrap();
        let sub = TelemetrySubscriber::new(&node, 16).unwrap();
        // 200 ticks, 8 at a time, while the subscriber reads none of them.
        for n in 0..200u32 {
            let mut t = TelemetryTick::new(&[1.0], &[0.0], &[1.0], TickSource::Policy).unwrap();
            t.tick = n;
            assert!(publisher.publish(&t));
            if n % 8 == 7 {
                let until = Instant::now() + Duration::from_secs(5);
                while !publisher.queue.is_empty() && Instant::now() < until {
                    std::thread::sleep(DRAIN_EVERY);
                }
            }
        }
        publisher.finish().unwrap();
        assert_eq!(publisher.dropped(), 0);
        let mut got = Vec::new();
        sub.drain(&mut got).unwrap();
        let ticks: Vec<u32> = got.iter().map(|t| t.tick).collect();
        assert_eq!(ticks, (184..200).collect::<Vec<_>>());
    }
}
