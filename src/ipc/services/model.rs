//! The model distribution, learner → policy server (latest model wins).

use std::time::{Duration, Instant};

use iceoryx2::node::Node;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::AllocationStrategy;
use iceoryx2::sample::Sample;

use super::common::{create_node, loan_err, open_err, port_err, recv_err, send_err, service_name};
use super::history::HistoryThread;
use super::names::ServiceNames;
use super::node::IpcNode;
use super::wake::{open_listener, Wake};
use crate::ipc::config::IpcConfig;
use crate::ipc::error::IpcError;
use crate::ipc::messages::ModelHeader;
use crate::ipc::variant::Svc;
use crate::ipc::wait::{wait_until, WaitStrategy};

/// Longest single block while waiting for a model (history arrives without a notification).
const MODEL_WAIT_SLICE: Duration = Duration::from_millis(25);

type ModelService =
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<Svc, [u8], ModelHeader>;

fn open_model_service(node: &Node<Svc>, name: &str) -> Result<ModelService, IpcError> {
    node.service_builder(&service_name(name)?)
        .publish_subscribe::<[u8]>()
        .user_header::<ModelHeader>()
        .max_publishers(2)
        .max_subscribers(4)
        .max_nodes(16)
        .history_size(1)
        .subscriber_max_buffer_size(1)
        .subscriber_max_borrowed_samples(2)
        .enable_safe_overflow(true)
        .open_or_create()
        .map_err(|e| open_err(name, e))
}

/// A received model: header and serialised body, read in place from shared memory.
pub struct ModelSample {
    sample: Sample<Svc, [u8], ModelHeader>,
}

impl std::fmt::Debug for ModelSample {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ModelSample")
            .field("header", self.header())
            .finish()
    }
}

impl ModelSample {
    /// The model's header.
    pub fn header(&self) -> &ModelHeader {
        self.sample.user_header()
    }

    /// The serialised model (already checked against the header's length and checksum).
    pub fn body(&self) -> &[u8] {
        self.sample.payload()
    }
}

/// The policy server's end of the model distribution (latest model wins).
pub struct ModelSubscriber {
    sub: Subscriber<Svc, [u8], ModelHeader>,
    listener: Option<Listener<Svc>>,
    names: ServiceNames,
}

impl std::fmt::Debug for ModelSubscriber {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ModelSubscriber")
            .field("service", &self.names.model)
            .finish()
    }
}

impl ModelSubscriber {
    /// Whether a model is waiting to be received (cheap, allocates nothing: the policy server
    /// checks it before answering each query, so a query never meets a stale model).
    pub fn has_pending(&self) -> Result<bool, IpcError> {
        self.sub
            .has_samples()
            .map_err(|e| recv_err(&self.names.model, e))
    }

    /// The newest model received since the last call, if any (older ones are dropped). A
    /// subscriber created after the publication still gets the latest model (service history)
    /// within a few tens of milliseconds. A body that fails its checksum is an error.
    pub fn try_receive_latest(&self) -> Result<Option<ModelSample>, IpcError> {
        let mut latest = None;
        loop {
            match self.sub.receive() {
                Ok(Some(sample)) => latest = Some(sample),
                Ok(None) => break,
                Err(e) => return Err(recv_err(&self.names.model, e)),
            }
        }
        match latest {
            Some(sample) => {
                let model = ModelSample { sample };
                model
                    .header()
                    .verify_body(model.body())
                    .map_err(|e| IpcError::payload(&self.names.model, e))?;
                Ok(Some(model))
            }
            None => Ok(None),
        }
    }

    /// Waits until a model is available or `deadline` passes.
    pub fn wait_latest(&self, deadline: Instant) -> Result<Option<ModelSample>, IpcError> {
        loop {
            if let Some(m) = self.try_receive_latest()? {
                return Ok(Some(m));
            }
            let now = Instant::now();
            if now >= deadline {
                return Ok(None);
            }
            let slice = (deadline - now).min(MODEL_WAIT_SLICE);
            match &self.listener {
                Some(l) if slice >= Duration::from_micros(2) => {
                    let wait_deadline = Some(now + slice);
                    // Wakes on a publication; history for a late subscriber arrives silently,
                    // hence the bounded slice.
                    let _: Option<()> = wait_until(
                        WaitStrategy::Block,
                        Some(l),
                        &self.names.model_wake,
                        wait_deadline,
                        || Ok(None),
                    )?;
                }
                _ => std::thread::sleep(slice.min(Duration::from_millis(1))),
            }
        }
    }
}

/// The learner's end of the model distribution. It owns a thread (with its own iceoryx2 node,
/// a [`HistoryThread`]) that publishes and keeps serving the latest model to subscribers that
/// connect later; the handle itself can be moved between threads.
pub struct ModelPublisher {
    thread: HistoryThread<(ModelHeader, Vec<u8>)>,
}

impl std::fmt::Debug for ModelPublisher {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ModelPublisher")
            .field("service", &self.thread.service)
            .finish()
    }
}

impl ModelPublisher {
    /// Starts the publisher thread with a node named `node_name`.
    pub fn new(config: &IpcConfig, node_name: &str) -> Result<Self, IpcError> {
        let names = ServiceNames::new(&config.prefix)?;
        let initial_bytes = config.model_initial_bytes.max(1);
        let node_name = node_name.to_string();
        let thread = HistoryThread::spawn(
            "pvi-model-pub",
            names.model.clone(),
            move || {
                let node = create_node(&node_name)?;
                let service = open_model_service(&node, &names.model)?;
                let publisher = service
                    .publisher_builder()
                    .initial_max_slice_len(initial_bytes)
                    .allocation_strategy(AllocationStrategy::PowerOfTwo)
                    .max_loaned_samples(1)
                    .create()
                    .map_err(|e| port_err(&names.model, "publisher", e))?;
                let wake = Wake::open(&node, &names.model_wake)?;
                Ok((node, publisher, wake, names))
            },
            |(_, publisher, wake, names), cmd: Option<(ModelHeader, Vec<u8>)>| {
                let Some((header, body)) = cmd else {
                    // Delivers the history (latest model) to subscribers that connected meanwhile.
                    let _ = publisher.update_connections();
                    return Ok(());
                };
                let mut sample = publisher
                    .loan_slice_uninit(body.len())
                    .map_err(|e| loan_err(&names.model, e))?;
                *sample.user_header_mut() = header;
                sample
                    .write_from_slice(&body)
                    .send()
                    .map_err(|e| send_err(&names.model, e))?;
                wake.notify(&names.model_wake)
            },
        )?;
        Ok(Self { thread })
    }

    /// Publishes `body` as the latest model; `header.body_len` and `header.checksum` are filled
    /// in from `body`. Returns once the model is in shared memory.
    pub fn publish(&self, header: ModelHeader, body: &[u8]) -> Result<(), IpcError> {
        let mut header = header;
        let filled = ModelHeader::for_body(header.version, header.format, body);
        header.body_len = filled.body_len;
        header.checksum = filled.checksum;
        self.thread.send((header, body.to_vec()))
    }
}

impl IpcNode {
    /// The policy server's port from the learner: receives the latest model.
    pub fn model_subscriber(&self) -> Result<ModelSubscriber, IpcError> {
        let n = &self.names;
        let service = open_model_service(&self.node, &n.model)?;
        let sub = service
            .subscriber_builder()
            .buffer_size(1)
            .history_request(1)
            .create()
            .map_err(|e| port_err(&n.model, "subscriber", e))?;
        Ok(ModelSubscriber {
            sub,
            listener: open_listener(&self.node, &n.model_wake, self.config.wait)?,
            names: n.clone(),
        })
    }
}
