//! [`HistoryThread`]: a publisher on a thread of its own that keeps serving its latest sample
//! to late subscribers (the policy announcement and the model distribution use it).

use std::sync::mpsc;
use std::thread::JoinHandle;
use std::time::Duration;

use crate::ipc::error::{Iceoryx2Error, IpcError};

/// How often a [`HistoryThread`] serves late subscribers their history.
const HISTORY_REFRESH: Duration = Duration::from_millis(20);

/// A publisher on a thread (and iceoryx2 node) of its own that keeps serving its latest sample
/// to subscribers that connect later: iceoryx2 delivers a service's history only when the
/// publisher updates its connections, which the thread does every [`HISTORY_REFRESH`]. The
/// handle can be moved between threads. Commands `C` are handed to the thread one at a time;
/// [`Self::send`] returns the thread's result.
pub(super) struct HistoryThread<C> {
    cmd: Option<mpsc::Sender<C>>,
    done: mpsc::Receiver<Result<(), IpcError>>,
    thread: Option<JoinHandle<()>>,
    pub(super) service: String,
}

impl<C: Send + 'static> HistoryThread<C> {
    /// Starts the thread: `setup` makes its ports (on the thread: they are `!Send`), then
    /// `step` runs with `Some(command)` for each command and `None` to refresh the connections.
    pub(super) fn spawn<S, Setup, Step>(
        thread_name: &str,
        service: String,
        setup: Setup,
        mut step: Step,
    ) -> Result<Self, IpcError>
    where
        Setup: FnOnce() -> Result<S, IpcError> + Send + 'static,
        Step: FnMut(&S, Option<C>) -> Result<(), IpcError> + Send + 'static,
    {
        let (cmd_tx, cmd_rx) = mpsc::channel::<C>();
        let (done_tx, done_rx) = mpsc::channel::<Result<(), IpcError>>();
        let thread = std::thread::Builder::new()
            .name(thread_name.to_string())
            .spawn(move || {
                let state = match setup() {
                    Ok(state) => state,
                    Err(e) => {
                        let _ = done_tx.send(Err(e));
                        return;
                    }
                };
                if done_tx.send(Ok(())).is_err() {
                    return;
                }
                loop {
                    match cmd_rx.recv_timeout(HISTORY_REFRESH) {
                        Ok(cmd) => {
                            if done_tx.send(step(&state, Some(cmd))).is_err() {
                                return;
                            }
                        }
                        Err(mpsc::RecvTimeoutError::Timeout) => {
                            let _ = step(&state, None);
                        }
                        Err(mpsc::RecvTimeoutError::Disconnected) => return,
                    }
                }
            })
            .map_err(|e| IpcError::CreatePort {
                service: service.clone(),
                port: "publisher thread",
                source: Iceoryx2Error::system(e),
            })?;
        let mut this = Self {
            cmd: Some(cmd_tx),
            done: done_rx,
            thread: Some(thread),
            service,
        };
        match this.done.recv() {
            Ok(Ok(())) => Ok(this),
            Ok(Err(e)) => {
                this.stop();
                Err(e)
            }
            Err(_) => {
                this.stop();
                Err(this.lost())
            }
        }
    }

    fn lost(&self) -> IpcError {
        IpcError::PublisherThread {
            service: self.service.clone(),
        }
    }

    /// Hands `cmd` to the thread and returns its outcome.
    pub(super) fn send(&self, cmd: C) -> Result<(), IpcError> {
        let tx = self.cmd.as_ref().ok_or_else(|| self.lost())?;
        tx.send(cmd).map_err(|_| self.lost())?;
        self.done.recv().map_err(|_| self.lost())?
    }

    fn stop(&mut self) {
        self.cmd = None;
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl<C> Drop for HistoryThread<C> {
    fn drop(&mut self) {
        self.cmd = None;
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}
