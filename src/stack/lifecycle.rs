//! The lifecycle of a stack process, separate from the work it does (the shape of copper-rs
//! tasks and of ros2_control's hardware interfaces): a task is built by its own `start`
//! (configure and activate: open its services, load what it needs), then [`drive`] calls
//! [`StackTask::step`] until the task is done or a stop is asked for, hands a failed step to
//! [`StackTask::on_error`], and ends with [`StackTask::stop`] (deactivate: write the reports),
//! whatever happened.

use super::StackError;
use std::sync::atomic::{AtomicBool, Ordering};

/// What a step says about the task.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Flow {
    /// More work may come: step again.
    Continue,
    /// The task finished its job.
    Done,
}

/// What to do after a failed step.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Recovery {
    /// The error was handled: step again.
    Continue,
    /// Stop the task and report the error.
    Stop,
}

/// A stack process's work, driven by [`drive`].
pub trait StackTask {
    /// What the task reports when it stops.
    type Report;

    /// One unit of work: wait (bounded, so that a stop is seen) for the next input and handle
    /// it.
    fn step(&mut self) -> Result<Flow, StackError>;

    /// A step failed with `error`: whether the task can go on. The default stops.
    fn on_error(&mut self, error: &StackError) -> Recovery {
        let _ = error;
        Recovery::Stop
    }

    /// Ends the task (after it is done, a stop, or an error it cannot go on from): writes its
    /// reports and returns the summary.
    fn stop(self) -> Result<Self::Report, StackError>;
}

/// The node of the stack process `name` ("plant", "learner", "policy"), opened after the
/// resources of dead nodes (a crashed earlier incarnation's) are removed; says how many were.
pub fn open_process_node(
    ipc: &crate::ipc::IpcConfig,
    name: &str,
) -> Result<crate::ipc::IpcNode, StackError> {
    let removed = crate::ipc::cleanup_stale_nodes(ipc)?;
    if removed > 0 {
        eprintln!("{name}: removed the resources of {removed} dead iceoryx2 node(s)");
    }
    Ok(crate::ipc::IpcNode::new(ipc, name)?)
}

/// Steps `task` until it is done or `stop` is set, then stops it. A step error the task does
/// not recover from is returned after the task was stopped (its reports written); an error
/// while stopping is returned when no step error came first.
pub fn drive<T: StackTask>(mut task: T, stop: &AtomicBool) -> Result<T::Report, StackError> {
    let mut failure = None;
    while !stop.load(Ordering::Relaxed) {
        match task.step() {
            Ok(Flow::Continue) => {}
            Ok(Flow::Done) => break,
            Err(e) => {
                if task.on_error(&e) == Recovery::Stop {
                    failure = Some(e);
                    break;
                }
            }
        }
    }
    let report = task.stop();
    match failure {
        Some(e) => Err(e),
        None => report,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Counts to `until`, failing at the steps in `fail_at`; recovers from the first failure
    /// only.
    struct Counter {
        steps: u32,
        until: u32,
        fail_at: Vec<u32>,
        recovered: u32,
        stopped: std::rc::Rc<std::cell::Cell<bool>>,
    }

    impl StackTask for Counter {
        type Report = u32;
        fn step(&mut self) -> Result<Flow, StackError> {
            self.steps += 1;
            if self.fail_at.contains(&self.steps) {
                return Err(StackError::StoppedWaiting {
                    waiting_for: "a test",
                });
            }
            Ok(if self.steps >= self.until {
                Flow::Done
            } else {
                Flow::Continue
            })
        }
        fn on_error(&mut self, _: &StackError) -> Recovery {
            self.recovered += 1;
            if self.recovered == 1 {
                Recovery::Continue
            } else {
                Recovery::Stop
            }
        }
        fn stop(self) -> Result<u32, StackError> {
            self.stopped.set(true);
            Ok(self.steps)
        }
    }

    fn counter(until: u32, fail_at: &[u32]) -> (Counter, std::rc::Rc<std::cell::Cell<bool>>) {
        let stopped = std::rc::Rc::new(std::cell::Cell::new(false));
        let task = Counter {
            steps: 0,
            until,
            fail_at: fail_at.to_vec(),
            recovered: 0,
            stopped: stopped.clone(),
        };
        (task, stopped)
    }

    #[test]
    fn a_task_runs_until_done_through_an_error_it_recovers_from() {
        let (task, stopped) = counter(5, &[2]);
        assert_eq!(drive(task, &AtomicBool::new(false)).unwrap(), 5);
        assert!(stopped.get());
    }

    #[test]
    fn an_error_it_cannot_recover_from_stops_it_and_is_returned() {
        let (task, stopped) = counter(10, &[2, 4]);
        let e = drive(task, &AtomicBool::new(false)).unwrap_err();
        assert!(matches!(e, StackError::StoppedWaiting { .. }), "{e}");
        assert!(stopped.get(), "stopped after the failure");
    }

    #[test]
    fn a_stop_asked_for_before_the_first_step_still_stops_the_task() {
        let (task, stopped) = counter(10, &[]);
        assert_eq!(drive(task, &AtomicBool::new(true)).unwrap(), 0);
        assert!(stopped.get());
    }
}
