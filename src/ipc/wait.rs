//! How a receiver waits for data: spinning on the shared-memory queue, blocking on an iceoryx2
//! event service, or spinning first and blocking after.

use std::fmt;
use std::str::FromStr;
use std::time::{Duration, Instant};

use iceoryx2::port::listener::{Listener, ListenerWaitError};
use serde::{Deserialize, Serialize};

use super::error::{Iceoryx2Error, IpcError};
use super::variant::Svc;

/// Default spin phase of [`WaitStrategy::SpinThenBlock`], in nanoseconds.
pub const DEFAULT_SPIN_NS: u64 = 50_000;

fn default_spin_ns() -> u64 {
    DEFAULT_SPIN_NS
}

/// How a receiver waits for the next sample.
///
/// Deserialises from the lower-case names `"busyspin"`, `"block"`, or
/// `{ spinthenblock = { spin_ns = 100000 } }` (TOML); parses from `busyspin`, `block`,
/// `spinthenblock` or `spinthenblock:<ns>` ([`FromStr`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum WaitStrategy {
    /// Poll in a tight loop (lowest latency, one core fully busy while waiting; needs a core of
    /// its own: two busy-spinning peers sharing a CPU wait for scheduler ticks).
    BusySpin,
    /// Poll for `spin_ns` nanoseconds (yielding the CPU between polls), then block on the
    /// event service.
    SpinThenBlock {
        /// Length of the spin phase in nanoseconds.
        #[serde(default = "default_spin_ns")]
        spin_ns: u64,
    },
    /// Block on the event service right away (no CPU used while waiting).
    Block,
}

impl Default for WaitStrategy {
    /// [`WaitStrategy::Block`], chosen by measurement (`cargo bench --bench ipc_roundtrip` on
    /// the 2-core target): it had the lowest or equal round-trip p99 of the three (≈ 35–80 µs,
    /// no deadline misses at 1 kHz) at ≈ 1–5 % CPU per process, and it degrades gracefully when
    /// the cores are shared. Busy spinning has a 2 µs median but needs a free core per
    /// waiting process: with the learner or any other load on a core its p99 became 5 ms and
    /// 10–50 % of the replies missed their 1 ms deadline. Spinning first did not beat blocking.
    fn default() -> Self {
        Self::Block
    }
}

impl WaitStrategy {
    /// Whether a receiver with this strategy needs an event listener.
    pub fn blocks(self) -> bool {
        !matches!(self, Self::BusySpin)
    }

    /// Short lower-case name (as accepted by [`FromStr`]).
    pub fn name(self) -> &'static str {
        match self {
            Self::BusySpin => "busyspin",
            Self::SpinThenBlock { .. } => "spinthenblock",
            Self::Block => "block",
        }
    }
}

impl fmt::Display for WaitStrategy {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::SpinThenBlock { spin_ns } => write!(f, "spinthenblock:{spin_ns}"),
            other => f.write_str(other.name()),
        }
    }
}

/// A wait strategy name that [`WaitStrategy::from_str`] does not know.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown wait strategy {0:?} (expected busyspin, block, spinthenblock[:<ns>])")]
pub struct ParseWaitStrategyError(pub String);

impl FromStr for WaitStrategy {
    type Err = ParseWaitStrategyError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let lower = s.trim().to_ascii_lowercase();
        match lower.as_str() {
            "busyspin" | "busy-spin" | "spin" => return Ok(Self::BusySpin),
            "block" => return Ok(Self::Block),
            "spinthenblock" | "spin-then-block" => return Ok(Self::default_spin_then_block()),
            _ => {}
        }
        if let Some(ns) = lower
            .strip_prefix("spinthenblock:")
            .or_else(|| lower.strip_prefix("spin-then-block:"))
        {
            if let Ok(spin_ns) = ns.parse::<u64>() {
                return Ok(Self::SpinThenBlock { spin_ns });
            }
        }
        Err(ParseWaitStrategyError(s.to_string()))
    }
}

impl WaitStrategy {
    fn default_spin_then_block() -> Self {
        Self::SpinThenBlock {
            spin_ns: DEFAULT_SPIN_NS,
        }
    }
}

/// Below this remaining time a blocking wait is replaced by spinning: the socket timeout of the
/// event listener has microsecond resolution and a zero timeout would block forever.
const MIN_BLOCK: Duration = Duration::from_micros(2);
/// Longest single blocking call when no deadline is given (so signals are seen regularly).
const MAX_BLOCK: Duration = Duration::from_millis(100);

/// Waits according to `strategy` until `poll` yields a value or `deadline` passes (`None`: no
/// limit); `event_service` names the listener's service in errors.
///
/// `poll` is called at least once. Without a listener the block phase degrades to short sleeps.
/// Allocates nothing and takes no lock on the success path.
pub fn wait_until<R>(
    strategy: WaitStrategy,
    listener: Option<&Listener<Svc>>,
    event_service: &str,
    deadline: Option<Instant>,
    mut poll: impl FnMut() -> Result<Option<R>, IpcError>,
) -> Result<Option<R>, IpcError> {
    if let Some(r) = poll()? {
        return Ok(Some(r));
    }
    let start = Instant::now();
    let yield_in_spin = matches!(strategy, WaitStrategy::SpinThenBlock { .. });
    let spin_until = match strategy {
        WaitStrategy::BusySpin => deadline,
        WaitStrategy::SpinThenBlock { spin_ns } => {
            let end = start + Duration::from_nanos(spin_ns);
            Some(match deadline {
                Some(d) if d < end => d,
                _ => end,
            })
        }
        WaitStrategy::Block => Some(start),
    };

    // Spin phase.
    loop {
        let now = Instant::now();
        if let Some(d) = deadline {
            if now >= d {
                return Ok(None);
            }
        }
        if let Some(end) = spin_until {
            if now >= end {
                break;
            }
        }
        if yield_in_spin {
            // Lets a process woken onto this CPU (typically the peer we wait for) run at once
            // instead of at the end of our spin phase.
            std::thread::yield_now();
        } else {
            std::hint::spin_loop();
        }
        if let Some(r) = poll()? {
            return Ok(Some(r));
        }
    }

    // Block phase.
    loop {
        let now = Instant::now();
        let remaining = match deadline {
            Some(d) if now >= d => return Ok(None),
            Some(d) => (d - now).min(MAX_BLOCK),
            None => MAX_BLOCK,
        };
        if remaining < MIN_BLOCK {
            std::hint::spin_loop();
        } else {
            match listener {
                Some(l) => block_on(l, event_service, remaining)?,
                None => std::thread::sleep(remaining.min(Duration::from_micros(50))),
            }
        }
        if let Some(r) = poll()? {
            return Ok(Some(r));
        }
    }
}

/// One blocking wait on the event listener (wake-ups carry no data; the caller re-polls).
///
/// A wait interrupted by a signal (EINTR) is a wake-up like any other: the caller re-polls and
/// waits again until its deadline. That covers a process stopped (SIGSTOP, Ctrl-Z) and resumed
/// (SIGCONT), which interrupts the wait without any handler; a stop request (SIGTERM, SIGINT)
/// is a flag the process's own loop checks, never the wait's outcome.
fn block_on(
    listener: &Listener<Svc>,
    event_service: &str,
    timeout: Duration,
) -> Result<(), IpcError> {
    match listener.timed_wait(|_| {}, timeout) {
        Ok(_) | Err(ListenerWaitError::InterruptSignal) => Ok(()),
        Err(e) => Err(IpcError::Wait {
            service: event_service.to_string(),
            source: Iceoryx2Error::new(e),
        }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parse_names() {
        assert_eq!(
            "busyspin".parse::<WaitStrategy>(),
            Ok(WaitStrategy::BusySpin)
        );
        assert_eq!("Block".parse::<WaitStrategy>(), Ok(WaitStrategy::Block));
        assert_eq!(
            "spinthenblock:2500".parse::<WaitStrategy>(),
            Ok(WaitStrategy::SpinThenBlock { spin_ns: 2500 })
        );
        assert_eq!(
            "spinthenblock".parse::<WaitStrategy>(),
            Ok(WaitStrategy::SpinThenBlock {
                spin_ns: DEFAULT_SPIN_NS
            })
        );
        assert!("sometimes".parse::<WaitStrategy>().is_err());
        for s in [
            WaitStrategy::BusySpin,
            WaitStrategy::Block,
            WaitStrategy::SpinThenBlock { spin_ns: 7 },
        ] {
            assert_eq!(s.to_string().parse::<WaitStrategy>(), Ok(s));
        }
    }

    #[test]
    fn deserialize_lowercase() {
        #[derive(Deserialize)]
        struct W {
            wait: WaitStrategy,
        }
        let w: W = toml::from_str("wait = \"busyspin\"").expect("busyspin");
        assert_eq!(w.wait, WaitStrategy::BusySpin);
        let w: W = toml::from_str("wait = \"block\"").expect("block");
        assert_eq!(w.wait, WaitStrategy::Block);
        let w: W = toml::from_str("wait = { spinthenblock = { spin_ns = 5000 } }").expect("stb");
        assert_eq!(w.wait, WaitStrategy::SpinThenBlock { spin_ns: 5000 });
        let w: W = toml::from_str("wait = { spinthenblock = {} }").expect("stb default");
        assert_eq!(
            w.wait,
            WaitStrategy::SpinThenBlock {
                spin_ns: DEFAULT_SPIN_NS
            }
        );
        assert!(toml::from_str::<W>("wait = \"BusySpin\"").is_err());
    }

    #[test]
    fn wait_without_data_times_out() {
        for s in [
            WaitStrategy::BusySpin,
            WaitStrategy::SpinThenBlock { spin_ns: 1000 },
            WaitStrategy::Block,
        ] {
            let t0 = Instant::now();
            let deadline = t0 + Duration::from_millis(3);
            let r: Option<()> =
                wait_until(s, None, "test", Some(deadline), || Ok(None)).expect("no error");
            assert!(r.is_none());
            assert!(t0.elapsed() >= Duration::from_millis(3));
        }
    }

    #[test]
    fn wait_returns_polled_value() {
        let mut n = 0;
        let r = wait_until(WaitStrategy::Block, None, "test", None, || {
            n += 1;
            Ok((n == 3).then_some(n))
        })
        .expect("no error");
        assert_eq!(r, Some(3));
    }
}
