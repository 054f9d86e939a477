//! Hot-path rule of the IPC layer: after setup and warm-up, sending a query, waiting for it,
//! answering it and receiving the reply allocate nothing, on either side, for every wait
//! strategy.

use std::sync::atomic::{AtomicBool, AtomicU32, Ordering};
use std::sync::{Arc, Barrier};
use std::time::{Duration, Instant};

use pvi::ipc::{ActionReply, IpcConfig, IpcNode, ReplyStatus, WaitStrategy};

#[path = "common/counting_alloc.rs"]
mod counting_alloc;
use counting_alloc::count_allocs;

fn unique_prefix(tag: &str) -> String {
    static N: AtomicU32 = AtomicU32::new(0);
    format!(
        "pvi-alloc-test/{}-{}-{tag}",
        std::process::id(),
        N.fetch_add(1, Ordering::Relaxed)
    )
}

const WARMUP: u64 = 200;
const MEASURED: u64 = 1000;

/// Round trips between a server thread and this thread; returns (client, server) allocations
/// during the measured phase.
fn measure(wait: WaitStrategy) -> (u64, u64) {
    let cfg = IpcConfig::with_prefix(unique_prefix(wait.name())).with_wait(wait);
    let stop = Arc::new(AtomicBool::new(false));
    let phase = Arc::new(Barrier::new(2));
    let server = {
        let (cfg, stop, phase) = (cfg.clone(), stop.clone(), phase.clone());
        std::thread::spawn(move || {
            let node = IpcNode::new(&cfg, "alloc-policy").expect("server node");
            let mut port = node.policy_server().expect("server port");
            let fallback =
                ActionReply::new(0, &[0.0], ReplyStatus::FallbackSafe, 0).expect("valid reply");
            let serve_until_stopped = |port: &mut pvi::ipc::PolicyServerPort| {
                let mut served = 0u64;
                while !stop.load(Ordering::Acquire) {
                    let deadline = Some(Instant::now() + Duration::from_millis(5));
                    let r = port
                        .serve(deadline, |q| {
                            ActionReply::new(0, &[q.state()[0] + 1.0], ReplyStatus::Ok, 1)
                                .unwrap_or(fallback)
                        })
                        .expect("serve");
                    served += u64::from(r.is_some());
                }
                served
            };
            phase.wait(); // ports exist
            let _ = serve_until_stopped(&mut port); // warm-up, until the client says so
            phase.wait(); // warm-up over
            stop.store(false, Ordering::Release);
            phase.wait(); // measured phase starts
            let (served, allocs) = count_allocs(|| serve_until_stopped(&mut port));
            (served, allocs)
        })
    };

    let node = IpcNode::new(&cfg, "alloc-plant").expect("client node");
    let mut client = node.policy_client().expect("client port");
    phase.wait();
    let run = |client: &mut pvi::ipc::PolicyClientPort, n: u64| {
        let mut ok = 0u64;
        let state = [0.25, -1.0, 3.0];
        for _ in 0..n {
            let deadline = Instant::now() + Duration::from_millis(200);
            client.send_query(&state).expect("send");
            if let Some(r) = client.wait_reply(deadline).expect("wait") {
                assert_eq!(r.action(), &[1.25]);
                ok += 1;
            }
        }
        ok
    };
    let warm = run(&mut client, WARMUP);
    assert!(warm >= WARMUP - 1, "warm-up answered {warm}/{WARMUP}");
    stop.store(true, Ordering::Release);
    phase.wait();
    phase.wait();
    let (ok, client_allocs) = count_allocs(|| run(&mut client, MEASURED));
    stop.store(true, Ordering::Release);
    let (served, server_allocs) = server.join().expect("server thread");
    assert_eq!(ok, MEASURED, "all measured queries must be answered");
    assert!(served >= MEASURED);
    (client_allocs, server_allocs)
}

#[test]
fn round_trips_do_not_allocate() {
    let mut report = Vec::new();
    for wait in [
        WaitStrategy::BusySpin,
        WaitStrategy::SpinThenBlock { spin_ns: 20_000 },
        WaitStrategy::Block,
    ] {
        let (c, s) = measure(wait);
        println!("{wait}: {MEASURED} round trips, client allocations {c}, server allocations {s}");
        report.push((wait, c, s));
    }
    for (wait, c, s) in report {
        assert_eq!(c, 0, "{wait}: client allocated {c} times");
        assert_eq!(s, 0, "{wait}: server allocated {s} times");
    }
}
