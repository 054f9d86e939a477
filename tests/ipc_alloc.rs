//! Hot-path rule of the IPC layer: after setup and warm-up, sending a query, waiting for it,
//! answering it and receiving the reply allocate nothing, on either side, for every wait
//! strategy.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicBool, AtomicU32, Ordering};
use std::sync::{Arc, Barrier};
use std::time::{Duration, Instant};

use pvi::ipc::{ActionReply, IpcConfig, IpcNode, ReplyStatus, WaitStrategy};

/// System allocator that counts the allocations of threads that switched counting on.
struct Counting;

thread_local! {
    static MEASURING: Cell<bool> = const { Cell::new(false) };
    static ALLOCS: Cell<u64> = const { Cell::new(0) };
}

fn note() {
    // `try_with`: the thread-local may already be gone while a thread shuts down.
    let _ = MEASURING.try_with(|m| {
        if m.get() {
            let n = ALLOCS.try_with(|a| {
                a.set(a.get() + 1);
                a.get()
            });
            if n == Ok(1) && std::env::var_os("PVI_ALLOC_TRACE").is_some() {
                m.set(false);
                eprintln!(
                    "first allocation:\n{}",
                    std::backtrace::Backtrace::force_capture()
                );
                m.set(true);
            }
        }
    });
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        note();
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        note();
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        note();
        unsafe { System.realloc(ptr, layout, new_size) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

/// Counts the allocations made by this thread while `f` runs.
fn count_allocs<R>(f: impl FnOnce() -> R) -> (R, u64) {
    ALLOCS.with(|a| a.set(0));
    MEASURING.with(|m| m.set(true));
    let r = f();
    MEASURING.with(|m| m.set(false));
    (r, ALLOCS.with(|a| a.get()))
}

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
