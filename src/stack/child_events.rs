//! What `pvi run`'s supervisor waits on: a child process that ended, and a stop signal
//! (SIGTERM, SIGINT, SIGHUP). Both arrive on one channel, so the supervisor blocks until
//! something happens (or its next restart is due) instead of polling its children.
//!
//! A child's end is observed without reaping it (`waitid` with `WNOWAIT`): its pid stays
//! reserved until the supervisor collects the status with [`std::process::Child::try_wait`],
//! so a signal sent to that pid can never reach another process.

use std::sync::mpsc::{channel, Receiver, Sender};
use std::thread::JoinHandle;
use std::time::Instant;

/// Something the supervisor must act on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum ChildEvent {
    /// The child with this pid ended; its status is ready to be collected.
    Exited(u32),
    /// A stop signal arrived.
    Stop,
}

/// The supervisor's inbox: child ends and stop signals.
pub(super) struct ChildEvents {
    sender: Sender<ChildEvent>,
    inbox: Receiver<ChildEvent>,
    signals: signal_hook::iterator::Handle,
    signal_thread: Option<JoinHandle<()>>,
}

impl ChildEvents {
    /// Starts listening for stop signals (alongside any other handler of them, such as the
    /// stop flag of [`super::process::stop_on_signals`]).
    pub(super) fn new() -> std::io::Result<Self> {
        let (sender, inbox) = channel();
        let mut signals = signal_hook::iterator::Signals::new([
            signal_hook::consts::SIGTERM,
            signal_hook::consts::SIGINT,
            signal_hook::consts::SIGHUP,
        ])?;
        let handle = signals.handle();
        let to_inbox = sender.clone();
        let signal_thread = std::thread::spawn(move || {
            for _ in signals.forever() {
                if to_inbox.send(ChildEvent::Stop).is_err() {
                    break;
                }
            }
        });
        Ok(Self {
            sender,
            inbox,
            signals: handle,
            signal_thread: Some(signal_thread),
        })
    }

    /// Sends [`ChildEvent::Exited`] when the child `pid` (a child of this process) ends. The
    /// watching thread ends with the child.
    pub(super) fn watch(&self, pid: u32) {
        let sender = self.sender.clone();
        std::thread::spawn(move || {
            wait_without_reaping(pid);
            let _ = sender.send(ChildEvent::Exited(pid));
        });
    }

    /// The next event, waiting until `until` (`None`: until one comes); `None` when the time
    /// ran out first.
    pub(super) fn next(&self, until: Option<Instant>) -> Option<ChildEvent> {
        match until {
            None => self.inbox.recv().ok(),
            Some(t) => self
                .inbox
                .recv_timeout(t.saturating_duration_since(Instant::now()))
                .ok(),
        }
    }
}

impl Drop for ChildEvents {
    fn drop(&mut self) {
        self.signals.close();
        if let Some(thread) = self.signal_thread.take() {
            let _ = thread.join();
        }
    }
}

/// Blocks until the child `pid` has ended, leaving it to be reaped. Returns at once when it
/// is not (or no longer) a child of this process.
fn wait_without_reaping(pid: u32) {
    loop {
        // SAFETY: siginfo_t is plain data, valid when zeroed; waitid writes into it.
        let mut info: libc::siginfo_t = unsafe { std::mem::zeroed() };
        // SAFETY: a valid pointer to `info`; WNOWAIT leaves the child unreaped.
        let r = unsafe {
            libc::waitid(
                libc::P_PID,
                pid, // id_t is the pid's type, u32
                &mut info,
                libc::WEXITED | libc::WNOWAIT,
            )
        };
        if r == 0 || std::io::Error::last_os_error().kind() != std::io::ErrorKind::Interrupted {
            return;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::process::Command;
    use std::time::Duration;

    #[test]
    fn a_child_that_ends_is_reported_and_still_reapable() {
        let events = ChildEvents::new().unwrap();
        let mut child = Command::new("sh").args(["-c", "exit 3"]).spawn().unwrap();
        events.watch(child.id());
        let deadline = Instant::now() + Duration::from_secs(30);
        assert_eq!(
            events.next(Some(deadline)),
            Some(ChildEvent::Exited(child.id()))
        );
        // Not reaped by the watcher: the status is the supervisor's to collect.
        let status = child.try_wait().unwrap().expect("the child has ended");
        assert_eq!(status.code(), Some(3));
    }

    #[test]
    fn a_running_child_sends_nothing_until_it_ends() {
        let events = ChildEvents::new().unwrap();
        let mut child = Command::new("sleep").arg("30").spawn().unwrap();
        events.watch(child.id());
        assert_eq!(
            events.next(Some(Instant::now() + Duration::from_millis(50))),
            None
        );
        child.kill().unwrap();
        let deadline = Instant::now() + Duration::from_secs(30);
        assert_eq!(
            events.next(Some(deadline)),
            Some(ChildEvent::Exited(child.id()))
        );
        assert!(child.wait().is_ok());
    }
}
