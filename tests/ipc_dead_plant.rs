//! A SIGKILLed plant or policy server leaves its blackboard writer entry taken: iceoryx2 0.10
//! does not release it with the dead node's resources (eclipse-iceoryx/iceoryx2 issue 2008),
//! so no process can write that board again while it lives. The boards are therefore named
//! after the server's incarnation: a server that lost its plant renews them, a restarted
//! server announces new ones, and the process that comes next takes over on its first try.
//! Its own test binary: the nodes it creates clean dead nodes as a side effect, which would
//! disturb `tests/ipc_stale.rs`.

use std::time::{Duration, Instant};

use pvi::ipc::{IpcConfig, IpcNode, PeerEvent, PeerWatch, PolicyServerPort, WaitStrategy};

#[path = "common/ipc_child.rs"]
mod ipc_child;
use ipc_child::{assert_round_trip, spawn_ready_child, READY};

const PLANT_ENV: &str = "PVI_IPC_DEAD_PLANT_PREFIX";
const SERVER_ENV: &str = "PVI_IPC_DEAD_SERVER_PREFIX";

/// Child role (only when started by the plant test below): a plant that queries once, then
/// waits to be killed.
#[test]
fn dead_plant_child_entry() {
    let Ok(prefix) = std::env::var(PLANT_ENV) else {
        return;
    };
    let cfg = IpcConfig::with_prefix(prefix).with_wait(WaitStrategy::Block);
    let node = IpcNode::new(&cfg, "dead-plant-child").expect("child node");
    let mut client = node.policy_client().expect("child client");
    client.send_query(&[1.0, 2.0]).expect("child query");
    println!("{READY}");
    std::thread::sleep(Duration::from_secs(60));
}

/// Child role (only when started by the server test below): a policy server that waits to be
/// killed.
#[test]
fn dead_server_child_entry() {
    let Ok(prefix) = std::env::var(SERVER_ENV) else {
        return;
    };
    let cfg = IpcConfig::with_prefix(prefix).with_wait(WaitStrategy::Block);
    let node = IpcNode::new(&cfg, "dead-server-child").expect("child node");
    let server = node.policy_server().expect("child server");
    println!("{READY} {:016x}", server.incarnation());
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
fn a_killed_plant_is_replaced_on_its_first_try_after_the_server_renews() {
    let prefix = format!("pvi-dead-plant-test/{}", std::process::id());
    let cfg = IpcConfig::with_prefix(prefix.clone()).with_wait(WaitStrategy::Block);
    let node = IpcNode::new(&cfg, "dead-plant-server").expect("node");
    let mut server = node.policy_server().expect("server");
    let mut watch = PeerWatch::new();

    let (mut child, _) = spawn_ready_child("dead_plant_child_entry", PLANT_ENV, &prefix);
    wait_for(&server, &mut watch, "the plant attached", |e| {
        matches!(e, PeerEvent::Arrived(_))
    });
    child.kill().expect("SIGKILL child");
    child.wait().expect("reap child");
    wait_for(&server, &mut watch, "the plant's death noticed", |e| {
        matches!(e, PeerEvent::Lost { .. })
    });

    // With the dead node's resources removed, its entry handle is still taken: a plant cannot
    // write the old board (if this starts to pass, iceoryx2 fixed issue 2008).
    server.clean_up_dead_clients(Duration::from_millis(500));
    assert_eq!(server.clients().expect("list").dead, 0);
    let plant_node = IpcNode::new(&cfg, "dead-plant-successor").expect("node");
    let refused = plant_node
        .policy_client()
        .expect_err("a plant cannot take the old board");
    assert!(
        refused.to_string().contains("HandleAlreadyExists"),
        "{refused}"
    );

    // The server renews: the restarted plant connects at once and completes a round trip.
    server.renew(&node).expect("renew");
    let mut client = plant_node
        .policy_client()
        .expect("a plant on the new boards");
    assert_eq!(client.server_incarnation(), server.incarnation());
    assert_round_trip(&mut client, &mut server);
    // The server's watch, reset by the loss, follows the new plant.
    assert!(matches!(
        watch.update(&server.clients().expect("list")),
        PeerEvent::Arrived(_)
    ));
}

#[test]
fn a_plant_follows_a_restarted_server_on_its_first_try() {
    let prefix = format!("pvi-dead-server-test/{}", std::process::id());
    let cfg = IpcConfig::with_prefix(prefix.clone()).with_wait(WaitStrategy::Block);
    let (mut child, incarnation) =
        spawn_ready_child("dead_server_child_entry", SERVER_ENV, &prefix);
    let node = IpcNode::new(&cfg, "dead-server-plant").expect("node");
    let mut client = node.policy_client().expect("a plant on the child's boards");
    assert_eq!(format!("{:016x}", client.server_incarnation()), incarnation);
    child.kill().expect("SIGKILL child");
    child.wait().expect("reap child");
    // The plant still holds the dead server's boards (their reply entry stays taken); the new
    // server needs none of them.
    let mut server = node.policy_server().expect("restarted server");
    assert!(client.follow_server(&node).expect("follow"));
    assert_eq!(client.server_incarnation(), server.incarnation());
    assert_round_trip(&mut client, &mut server);
}
