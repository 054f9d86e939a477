//! A process that is SIGKILLed leaves its iceoryx2 node behind (here a policy server: its
//! announcement publisher and the writer of its reply board); `cleanup_stale_nodes` finds and
//! removes it, after which a new server and plant can take over the stack.

use std::time::{Duration, Instant};

use pvi::ipc::cleanup::dead_node_names;
use pvi::ipc::{cleanup_stale_nodes, IpcConfig, IpcNode, WaitStrategy};

#[path = "common/ipc_child.rs"]
mod ipc_child;
use ipc_child::{assert_round_trip, spawn_ready_child, READY};

const CHILD_ENV: &str = "PVI_IPC_STALE_CHILD_PREFIX";

/// Child role (only when started by `killed_server_is_cleaned_up`): holds a policy server port
/// until killed.
#[test]
fn stale_child_entry() {
    let Ok(prefix) = std::env::var(CHILD_ENV) else {
        return;
    };
    let cfg = IpcConfig::with_prefix(prefix).with_wait(WaitStrategy::Block);
    let name = format!("stale-child-{}", std::process::id());
    let node = IpcNode::new(&cfg, &name).expect("child node");
    let _server = node.policy_server().expect("child server");
    println!("{READY} {name}");
    std::thread::sleep(Duration::from_secs(60));
}

#[test]
fn killed_server_is_cleaned_up() {
    let prefix = format!("pvi-stale-test/{}", std::process::id());
    let cfg = IpcConfig::with_prefix(prefix.clone()).with_wait(WaitStrategy::Block);

    let (mut child, child_node) = spawn_ready_child("stale_child_entry", CHILD_ENV, &prefix);
    child.kill().expect("SIGKILL child");
    child.wait().expect("reap child");

    // The dead node is listed as dead.
    let t0 = Instant::now();
    loop {
        let dead = dead_node_names().expect("list nodes");
        if dead.iter().any(|n| n == &child_node) {
            break;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(5),
            "{child_node} not listed as dead: {dead:?}"
        );
        std::thread::sleep(Duration::from_millis(20));
    }

    // No node exists in this process yet (iceoryx2 also cleans dead nodes whenever a node is
    // created or a service opened, which would hide what `cleanup_stale_nodes` does).
    let cleaned = cleanup_stale_nodes(&cfg).expect("cleanup");
    let dead = dead_node_names().expect("list nodes");
    assert!(
        !dead.iter().any(|n| n == &child_node),
        "{child_node} still dead after cleanup ({cleaned} cleaned): {dead:?}"
    );
    // Only another process cleaning up in the same instant could have taken it from us.
    assert!(cleaned >= 1, "cleanup_stale_nodes removed nothing");
    println!("cleanup_stale_nodes removed {cleaned} node(s)");

    // The stack works again: a new server and a plant complete a round trip.
    let node = IpcNode::new(&cfg, "stale-survivor").expect("node");
    let mut server = node.policy_server().expect("new server after cleanup");
    let mut client = node.policy_client().expect("plant");
    assert_round_trip(&mut client, &mut server);
}
