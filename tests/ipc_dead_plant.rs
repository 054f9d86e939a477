//! A SIGKILLed plant leaves its writer entry of the query board taken (iceoryx2 0.10 does not
//! release it with the dead node's resources): the policy server sees the plant die
//! (`PeerWatch`), finds the board unwritable, and only a board it lets go of and reopens takes
//! a new plant. Its own test binary: the nodes it creates clean dead nodes as a side effect,
//! which would disturb `tests/ipc_stale.rs`.

use std::time::{Duration, Instant};

use pvi::ipc::{IpcConfig, IpcNode, PeerEvent, PeerWatch, PolicyServerPort, WaitStrategy};

#[path = "common/ipc_child.rs"]
mod ipc_child;
use ipc_child::{assert_round_trip, spawn_ready_child, READY};

const CHILD_ENV: &str = "PVI_IPC_DEAD_PLANT_PREFIX";

/// Child role (only when started by the test below): a plant that queries once, then waits to
/// be killed.
#[test]
fn dead_plant_child_entry() {
    let Ok(prefix) = std::env::var(CHILD_ENV) else {
        return;
    };
    let cfg = IpcConfig::with_prefix(prefix).with_wait(WaitStrategy::Block);
    let node = IpcNode::new(&cfg, "dead-plant-child").expect("child node");
    let mut client = node.policy_client().expect("child client");
    client.send_query(&[1.0, 2.0]).expect("child query");
    println!("{READY}");
    std::thread::sleep(Duration::from_secs(60));
}

/// Polls `watch` on the server's board until `event` matches, for up to 5 s.
fn wait_for(
    server: &PolicyServerPort,
    watch: &mut PeerWatch,
    what: &str,
    event: impl Fn(PeerEvent) -> bool,
) {
    let t0 = Instant::now();
    loop {
        let clients = server.clients().expect("list clients");
        if event(watch.update(&clients)) {
            return;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(5),
            "{what}: clients {clients:?}"
        );
        std::thread::sleep(Duration::from_millis(10));
    }
}

#[test]
fn a_killed_plant_blocks_the_query_board_until_the_server_reopens_it() {
    let prefix = format!("pvi-dead-plant-test/{}", std::process::id());
    let cfg = IpcConfig::with_prefix(prefix.clone()).with_wait(WaitStrategy::Block);
    let node = IpcNode::new(&cfg, "dead-plant-server").expect("node");
    let server = node.policy_server().expect("server");
    let mut watch = PeerWatch::new();
    assert!(
        server.query_board_is_writable(),
        "a new board takes a plant"
    );

    let (mut child, _) = spawn_ready_child("dead_plant_child_entry", CHILD_ENV, &prefix);
    wait_for(&server, &mut watch, "the plant attached", |e| {
        matches!(e, PeerEvent::Arrived(_))
    });

    child.kill().expect("SIGKILL child");
    child.wait().expect("reap child");
    wait_for(&server, &mut watch, "the plant's death noticed", |e| {
        matches!(e, PeerEvent::Lost { .. })
    });

    // With the dead node's resources removed, its entry handle is still taken: the server's
    // check and a real plant agree that the board cannot be written.
    server.clean_up_dead_clients(Duration::from_millis(500));
    assert_eq!(server.clients().expect("list").dead, 0);
    assert!(!server.query_board_is_writable());
    let plant_node = IpcNode::new(&cfg, "dead-plant-successor").expect("node");
    let refused = plant_node
        .policy_client()
        .expect_err("a plant cannot take the old board");
    assert!(
        refused.to_string().contains("HandleAlreadyExists"),
        "{refused}"
    );

    // Let go and reopen: the board is new, and a restarted plant completes a round trip.
    drop(server);
    let mut server = node.policy_server().expect("reopened server");
    assert!(server.query_board_is_writable());
    let mut client = plant_node
        .policy_client()
        .expect("a plant on the new board");
    assert_round_trip(&mut client, &mut server);
    // The server's watch, reset by the loss, follows the new plant.
    assert!(matches!(
        watch.update(&server.clients().expect("list")),
        PeerEvent::Arrived(_)
    ));
}
