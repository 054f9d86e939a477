//! The iceoryx2 service variant every port is built on.

/// The iceoryx2 service variant used by every port (inter-process, single-threaded ports).
pub type Svc = iceoryx2::service::ipc::Service;
