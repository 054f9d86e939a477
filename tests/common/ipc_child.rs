//! Helpers of the tests that kill a process holding iceoryx2 ports: start the test binary
//! itself as that process, and check that a plant and a policy server talk.

use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use pvi::ipc::{ActionReply, PolicyClientPort, PolicyServerPort, ReplyStatus};

/// What a child prints once its ports are open, followed by its node name.
pub const READY: &str = "PVI_CHILD_READY";

/// Runs the test `entry` of this binary as a child with `env_key=env_value` and waits until it
/// prints [`READY`]; the child and what followed `READY` on its line.
pub fn spawn_ready_child(entry: &str, env_key: &str, env_value: &str) -> (Child, String) {
    let mut child = Command::new(std::env::current_exe().expect("test binary"))
        .args([entry, "--exact", "--nocapture", "--test-threads=1"])
        .env(env_key, env_value)
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .expect("spawn child");
    let stdout = child.stdout.take().expect("child stdout");
    for line in BufReader::new(stdout).lines() {
        let line = line.expect("child output");
        // The harness may print "test <entry> ... " on the same line first.
        if let Some((_, rest)) = line.split_once(READY) {
            return (child, rest.trim().to_string());
        }
    }
    let _ = child.kill();
    let _ = child.wait();
    panic!("child {entry} ended without becoming ready");
}

/// One query from `client` answered by `server`: both ends see the same sequence number and
/// action.
pub fn assert_round_trip(client: &mut PolicyClientPort, server: &mut PolicyServerPort) {
    let seq = client.send_query(&[3.0]).expect("send");
    let q = server
        .wait_query(Some(Instant::now() + Duration::from_secs(1)))
        .expect("wait query")
        .expect("query");
    assert_eq!(q.seq, seq);
    let reply = ActionReply::new(q.seq, &[0.5], ReplyStatus::Ok, 1).expect("reply");
    server.send_reply(&reply).expect("send reply");
    let r = client
        .wait_reply(Instant::now() + Duration::from_secs(1))
        .expect("wait reply")
        .expect("reply");
    assert_eq!(r.action(), &[0.5]);
}
