//! The bridge's Python process: started with the embedded script, its first stdout line read as
//! the handshake, its stderr forwarded (prefixed) and its last lines kept for error messages.

use super::{GymError, GymErrorKind, GymSpaces, GymnasiumConfig, BRIDGE_SCRIPT, INSTALL_LINE};
use std::collections::VecDeque;
use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::sync::{Arc, Mutex};
use std::time::Duration;

/// Lines of the bridge's stderr kept for an error message.
const STDERR_TAIL: usize = 12;

/// A running bridge process.
pub(super) struct BridgeProcess {
    child: Child,
    env: String,
    stdout: mpsc::Receiver<String>,
    stderr_tail: Arc<Mutex<VecDeque<String>>>,
}

impl BridgeProcess {
    /// Starts the bridge for `config`; with `service`, it serves on the plant's services of that
    /// base name, else it only describes the environment.
    pub(super) fn spawn(config: &GymnasiumConfig, service: Option<&str>) -> Result<Self, GymError> {
        let kwargs = serde_json::Value::Object(config.kwargs.clone()).to_string();
        let mut command = Command::new(&config.python);
        command
            .arg("-c")
            .arg(BRIDGE_SCRIPT)
            .args(["--env", &config.env, "--kwargs", &kwargs])
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped());
        if !config.python_path.is_empty() {
            let inherited = std::env::var_os("PYTHONPATH");
            let paths = config.python_path.iter().cloned().chain(
                inherited
                    .iter()
                    .flat_map(std::env::split_paths)
                    .collect::<Vec<_>>(),
            );
            if let Ok(joined) = std::env::join_paths(paths) {
                command.env("PYTHONPATH", joined);
            }
        }
        if let Some(state) = &config.initial_state {
            command.args([
                "--initial-state",
                &serde_json::to_string(state).unwrap_or_default(),
            ]);
        }
        match service {
            Some(base) => command.args(["--service", base, "--on-end", config.on_end.as_arg()]),
            None => command.arg("--describe"),
        };
        let mut child = command.spawn().map_err(|e| {
            GymError::new(
                GymErrorKind::NoPython,
                format!(
                    "plant.gymnasium.python = \"{}\" cannot be started ({e}): install Python 3 \
                     and then `{INSTALL_LINE}`, or name an interpreter that has them",
                    config.python
                ),
            )
        })?;
        let (tx, stdout) = mpsc::channel();
        if let Some(out) = child.stdout.take() {
            std::thread::spawn(move || {
                for line in BufReader::new(out).lines().map_while(Result::ok) {
                    if tx.send(line).is_err() {
                        break;
                    }
                }
            });
        }
        let stderr_tail = Arc::new(Mutex::new(VecDeque::new()));
        if let Some(err) = child.stderr.take() {
            let tail = Arc::clone(&stderr_tail);
            let pid = child.id();
            std::thread::spawn(move || {
                for line in BufReader::new(err).lines().map_while(Result::ok) {
                    eprintln!("gymnasium bridge (pid {pid}): {line}");
                    if let Ok(mut t) = tail.lock() {
                        if t.len() == STDERR_TAIL {
                            t.pop_front();
                        }
                        t.push_back(line);
                    }
                }
            });
        }
        Ok(Self {
            child,
            env: config.env.clone(),
            stdout,
            stderr_tail,
        })
    }

    /// The process id.
    pub(super) fn pid(&self) -> u32 {
        self.child.id()
    }

    /// Waits up to `timeout` for the handshake line and returns the spaces it reports, or the
    /// bridge's own reason (its `kind` and message), or why no line came.
    pub(super) fn handshake(&mut self, timeout: Duration) -> Result<GymSpaces, GymError> {
        let line = match self.stdout.recv_timeout(timeout) {
            Ok(line) => line,
            Err(mpsc::RecvTimeoutError::Timeout) => {
                self.kill();
                return Err(GymError::new(
                    GymErrorKind::Timeout,
                    format!(
                        "the gymnasium bridge for \"{}\" did not start within \
                         plant.gymnasium.start_timeout_s = {} s{}",
                        self.env,
                        timeout.as_secs_f64(),
                        self.stderr_suffix()
                    ),
                ));
            }
            Err(mpsc::RecvTimeoutError::Disconnected) => {
                let status = self.child.wait().map(|s| s.to_string()).unwrap_or_default();
                // The stderr thread may still be reading the last lines.
                std::thread::sleep(Duration::from_millis(50));
                return Err(GymError::new(
                    GymErrorKind::Died,
                    format!(
                        "the gymnasium bridge for \"{}\" exited before its handshake ({status}){}",
                        self.env,
                        self.stderr_suffix()
                    ),
                ));
            }
        };
        parse_handshake(&line).inspect_err(|_| self.reap())
    }

    /// `Some(status)` once the process has exited.
    pub(super) fn exited(&mut self) -> Option<String> {
        match self.child.try_wait() {
            Ok(Some(status)) => Some(status.to_string()),
            Ok(None) => None,
            Err(e) => Some(format!("unknown status ({e})")),
        }
    }

    /// `"; last stderr: …"` with the bridge's last stderr lines, or nothing.
    pub(super) fn stderr_suffix(&self) -> String {
        let tail = self
            .stderr_tail
            .lock()
            .map(|t| t.iter().cloned().collect::<Vec<_>>().join(" | "))
            .unwrap_or_default();
        if tail.is_empty() {
            String::new()
        } else {
            format!("; its last stderr: {tail}")
        }
    }

    /// Waits briefly for the process to exit on its own, then kills it.
    pub(super) fn reap(&mut self) {
        for _ in 0..50 {
            if self.exited().is_some() {
                return;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        self.kill();
    }

    /// Kills the process and collects its status.
    pub(super) fn kill(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Drop for BridgeProcess {
    fn drop(&mut self) {
        if self.exited().is_none() {
            self.kill();
        }
    }
}

/// The handshake line's spaces, or the error it reports.
fn parse_handshake(line: &str) -> Result<GymSpaces, GymError> {
    let value: serde_json::Value = serde_json::from_str(line).map_err(|e| {
        GymError::new(
            GymErrorKind::Protocol,
            format!("the gymnasium bridge's first line is not its JSON handshake ({e}): {line}"),
        )
    })?;
    if value.get("ok") == Some(&serde_json::Value::Bool(true)) {
        let mut fields = value;
        if let Some(map) = fields.as_object_mut() {
            map.remove("ok");
        }
        return serde_json::from_value(fields).map_err(|e| {
            GymError::new(
                GymErrorKind::Protocol,
                format!("the gymnasium bridge's handshake does not describe spaces ({e}): {line}"),
            )
        });
    }
    let kind = value.get("kind").and_then(|k| k.as_str()).unwrap_or("");
    let message = value
        .get("message")
        .and_then(|m| m.as_str())
        .unwrap_or(line);
    Err(GymError::new(GymErrorKind::from_bridge(kind), message))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_handshake_gives_spaces_or_the_bridges_reason() {
        let ok = r#"{"ok": true, "observation": {"dim": 2, "low": [-1.2, null], "high": [0.6, null]},
            "action": {"dim": 1, "low": [-1.0], "high": [1.0]}, "step_seconds": null, "max_episode_steps": 999}"#;
        let spaces = parse_handshake(&ok.replace('\n', " ")).unwrap();
        assert_eq!(spaces.observation.low, vec![Some(-1.2), None]);
        assert_eq!(spaces.observation.finite_bounds(), Err(1));
        assert_eq!(spaces.action.finite_bounds(), Ok((vec![-1.0], vec![1.0])));
        let err = parse_handshake(r#"{"ok": false, "kind": "discrete-action", "message": "the action space is Discrete(2)"}"#)
            .unwrap_err();
        assert_eq!(err.kind, GymErrorKind::DiscreteAction);
        assert!(err.message.contains("Discrete(2)"));
        let err = parse_handshake("Traceback (most recent call last):").unwrap_err();
        assert_eq!(err.kind, GymErrorKind::Protocol);
    }
}
