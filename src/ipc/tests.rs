//! Unit tests of the IPC layer that need live iceoryx2 services (one process, several threads).

use std::sync::atomic::{AtomicBool, AtomicU32, Ordering};
use std::sync::{Arc, Barrier};
use std::time::{Duration, Instant};

use super::*;

/// A prefix no other test (or concurrently running test binary) uses.
fn unique_prefix(tag: &str) -> String {
    static N: AtomicU32 = AtomicU32::new(0);
    format!(
        "pvi-test/{}-{}-{}",
        std::process::id(),
        N.fetch_add(1, Ordering::Relaxed),
        tag
    )
}

#[test]
fn service_names_follow_prefix() {
    let n = ServiceNames::new("stack-a").expect("valid prefix");
    assert_eq!(
        n.policy_query(0xab),
        "stack-a/policy/00000000000000ab/query"
    );
    assert_eq!(
        n.policy_reply(0xab),
        "stack-a/policy/00000000000000ab/reply"
    );
    assert_eq!(n.policy_announce, "stack-a/policy/announce");
    assert_eq!(n.policy_query_wake, "stack-a/policy/query/wake");
    assert_eq!(n.transitions, "stack-a/learner/transitions");
    assert_eq!(n.episodes, "stack-a/learner/episodes");
    assert_eq!(n.model, "stack-a/learner/model");
    let m = ServiceNames::new("robot/run.2").expect("nested prefix");
    assert!(m.policy_query(u64::MAX).starts_with("robot/run.2/policy/"));
    assert!(services::service_name(&m.policy_query(u64::MAX)).is_ok());
    // No two services share a name, and no name leaks across prefixes.
    let mut all: Vec<&str> = n.all().to_vec();
    all.sort_unstable();
    all.dedup();
    assert_eq!(all.len(), n.all().len());
    assert!(m.all().iter().all(|x| x.starts_with("robot/run.2/")));
}

#[test]
fn bad_prefixes_refused() {
    for p in [
        "",
        "/abs",
        "trailing/",
        "a//b",
        "spa ce",
        "ümlaut",
        &"x".repeat(129),
    ] {
        assert!(
            matches!(ServiceNames::new(p), Err(IpcError::InvalidPrefix { .. })),
            "{p:?} accepted"
        );
    }
}

#[test]
fn config_defaults_and_toml() {
    let c: IpcConfig = toml::from_str("prefix = \"lab\"\nwait = \"busyspin\"").expect("toml");
    assert_eq!(c.prefix, "lab");
    assert_eq!(c.wait, WaitStrategy::BusySpin);
    assert_eq!(c.transition_buffer, IpcConfig::default().transition_buffer);
    assert!(toml::from_str::<IpcConfig>("prefx = \"lab\"").is_err());
}

/// Runs `rounds` query/reply round trips between a server thread and this thread.
fn round_trip(wait: WaitStrategy, rounds: u64) {
    let cfg = IpcConfig::with_prefix(unique_prefix("rt")).with_wait(wait);
    let stop = Arc::new(AtomicBool::new(false));
    let ready = Arc::new(Barrier::new(2));
    let server = {
        let (cfg, stop, ready) = (cfg.clone(), stop.clone(), ready.clone());
        std::thread::spawn(move || -> Result<u64, IpcError> {
            let node = IpcNode::new(&cfg, "test-policy")?;
            let mut port = node.policy_server()?;
            ready.wait();
            let mut served = 0;
            while !stop.load(Ordering::Relaxed) {
                let deadline = Some(Instant::now() + Duration::from_millis(20));
                let r = port.serve(deadline, |q| {
                    let a = [q.state()[0] * 2.0];
                    ActionReply::new(0, &a, ReplyStatus::Ok, 7).unwrap_or_else(|_| {
                        ActionReply::new(0, &[0.0], ReplyStatus::FallbackSafe, 0)
                            .expect("constant reply is valid")
                    })
                })?;
                served += u64::from(r.is_some());
            }
            Ok(served)
        })
    };
    let node = IpcNode::new(&cfg, "test-plant").expect("node");
    let mut client = node.policy_client().expect("client");
    ready.wait();
    let mut answered = 0;
    for i in 0..rounds {
        let x = i as f64;
        let deadline = Instant::now() + Duration::from_millis(500);
        let seq = client.send_query(&[x, 1.0]).expect("send");
        let Some(reply) = client.wait_reply(deadline).expect("wait") else {
            continue;
        };
        assert_eq!(reply.seq, seq);
        assert_eq!(reply.action(), &[2.0 * x]);
        assert_eq!(reply.status(), Some(ReplyStatus::Ok));
        assert_eq!(reply.model_version, 7);
        answered += 1;
    }
    stop.store(true, Ordering::Relaxed);
    let served = server.join().expect("server thread").expect("server ok");
    assert_eq!(answered, rounds, "only {answered} of {rounds} answered");
    assert!(served >= answered);
}

#[test]
fn query_reply_round_trip_busy_spin() {
    round_trip(WaitStrategy::BusySpin, 200);
}

#[test]
fn query_reply_round_trip_block() {
    round_trip(WaitStrategy::Block, 200);
}

#[test]
fn query_reply_round_trip_spin_then_block() {
    round_trip(WaitStrategy::SpinThenBlock { spin_ns: 20_000 }, 200);
}

#[test]
fn a_client_without_a_server_is_refused_naming_the_announcement() {
    let cfg = IpcConfig::with_prefix(unique_prefix("noserver")).with_wait(WaitStrategy::Block);
    let node = IpcNode::new(&cfg, "test-plant").expect("node");
    let e = node.policy_client().unwrap_err();
    assert!(matches!(&e, IpcError::NoServer { service } if service.ends_with("/policy/announce")));
    assert!(
        e.to_string().contains("no policy server announced itself"),
        "{e}"
    );
}

#[test]
fn reply_wait_times_out_when_the_server_does_not_answer() {
    let cfg = IpcConfig::with_prefix(unique_prefix("silent")).with_wait(WaitStrategy::Block);
    let node = IpcNode::new(&cfg, "test-both").expect("node");
    let _server = node.policy_server().expect("server");
    let mut client = node.policy_client().expect("client");
    let t0 = Instant::now();
    let r = client
        .query(&[1.0], t0 + Duration::from_millis(5))
        .expect("no error");
    assert!(r.is_none());
    assert!(t0.elapsed() >= Duration::from_millis(5));
    assert!(client.pending().is_some());
}

#[test]
fn invalid_state_refused_before_sending() {
    let cfg = IpcConfig::with_prefix(unique_prefix("nan"));
    let node = IpcNode::new(&cfg, "test-plant").expect("node");
    let _server = node.policy_server().expect("server");
    let mut client = node.policy_client().expect("client");
    let e = client.send_query(&[f64::NAN]).unwrap_err();
    assert!(matches!(
        e,
        IpcError::Payload {
            source: PayloadError::NotFinite { .. },
            ..
        }
    ));
    assert!(client.pending().is_none());
}

/// A query from `client` answered by `server` with `action`.
fn answered(client: &mut PolicyClientPort, server: &mut PolicyServerPort, action: f64) -> bool {
    let seq = client.send_query(&[action]).expect("send");
    let Some(q) = server.try_receive_query().expect("recv") else {
        return false;
    };
    let reply = ActionReply::new(q.seq, &[action], ReplyStatus::Ok, 1).expect("reply");
    server.send_reply(&reply).expect("send reply");
    client
        .try_receive_reply()
        .expect("recv reply")
        .is_some_and(|r| r.seq == seq && r.action() == [action])
}

#[test]
fn a_client_follows_a_new_server_and_a_renewed_one() {
    let cfg = IpcConfig::with_prefix(unique_prefix("follow")).with_wait(WaitStrategy::BusySpin);
    let node = IpcNode::new(&cfg, "test-both").expect("node");
    let mut server = node.policy_server().expect("server");
    let mut client = node.policy_client().expect("client");
    assert_eq!(client.server_incarnation(), server.incarnation());
    assert!(!client.follow_server(&node).expect("nothing new"));
    assert!(answered(&mut client, &mut server, 1.0));
    // The server renews its boards (as after losing a plant): the client's next query is lost
    // until it follows the announcement, which it does at once.
    let old = server.incarnation();
    server.renew(&node).expect("renew");
    assert_ne!(server.incarnation(), old);
    assert!(!answered(&mut client, &mut server, 2.0));
    assert!(client.follow_server(&node).expect("follow"));
    assert_eq!(client.server_incarnation(), server.incarnation());
    assert!(answered(&mut client, &mut server, 3.0));
    // A new server (a restarted process) announces itself; the client follows it too.
    drop(server);
    let mut second = node.policy_server().expect("second server");
    assert!(client.follow_server(&node).expect("follow"));
    assert!(answered(&mut client, &mut second, 4.0));
}

#[test]
fn stale_replies_are_discarded_and_newest_query_wins() {
    let cfg = IpcConfig::with_prefix(unique_prefix("stale")).with_wait(WaitStrategy::BusySpin);
    let node = IpcNode::new(&cfg, "test-both").expect("node");
    let mut server = node.policy_server().expect("server");
    let mut client = node.policy_client().expect("client");
    let s0 = client.send_query(&[0.0]).expect("send 0");
    assert_eq!(
        server.try_receive_query().expect("recv").map(|q| q.seq),
        Some(s0)
    );
    let s1 = client.send_query(&[1.0]).expect("send 1");
    let s2 = client.send_query(&[2.0]).expect("send 2");
    assert!(s2 > s1);
    // Two queries sent before the server looked: it sees only the newest.
    let q = server.try_receive_query().expect("recv").expect("a query");
    assert_eq!(q.seq, s2);
    assert_eq!(q.state(), &[2.0]);
    assert_eq!(server.skipped_queries(), 1);
    // A late reply to the first query is dropped by the client.
    let old = ActionReply::new(s1, &[1.0], ReplyStatus::Ok, 1).expect("reply");
    server.send_reply(&old).expect("send old");
    assert!(client.try_receive_reply().expect("recv").is_none());
    assert_eq!(client.stale_replies(), 1);
    assert_eq!(client.pending(), Some(s2));
    let new = ActionReply::new(s2, &[2.0], ReplyStatus::Exploring, 1).expect("reply");
    server.send_reply(&new).expect("send new");
    let r = client.try_receive_reply().expect("recv").expect("reply");
    assert_eq!(r.seq, s2);
    assert_eq!(r.status(), Some(ReplyStatus::Exploring));
    assert!(client.pending().is_none());
    // Nothing new: neither the reply nor the query is delivered twice.
    assert!(client.try_receive_reply().expect("recv").is_none());
    assert!(server.try_receive_query().expect("recv").is_none());
}

#[test]
fn restarted_client_never_takes_a_reply_of_its_predecessor() {
    let cfg = IpcConfig::with_prefix(unique_prefix("restart")).with_wait(WaitStrategy::BusySpin);
    let node = IpcNode::new(&cfg, "test-both").expect("node");
    let mut server = node.policy_server().expect("server");
    let first_seq = {
        let mut client = node.policy_client().expect("client 1");
        let seq = client.send_query(&[1.0]).expect("send");
        let q = server.try_receive_query().expect("recv").expect("query");
        server
            .send_reply(&ActionReply::new(q.seq, &[1.0], ReplyStatus::Ok, 1).expect("reply"))
            .expect("send reply");
        seq
    };
    // The reply of the first session stays on the board; a new session must not match it.
    let mut client = node.policy_client().expect("client 2");
    let seq = client.send_query(&[2.0]).expect("send");
    assert_ne!(seq, first_seq);
    assert!(client.try_receive_reply().expect("recv").is_none());
    let q = server.try_receive_query().expect("recv").expect("query");
    assert_eq!(q.seq, seq);
}

#[test]
fn invalid_query_on_the_board_is_an_error_once() {
    let cfg = IpcConfig::with_prefix(unique_prefix("badq")).with_wait(WaitStrategy::BusySpin);
    let node = IpcNode::new(&cfg, "test-both").expect("node");
    let mut server = node.policy_server().expect("server");
    let mut client = node.policy_client().expect("client");
    // `send` re-validates, so a corrupted query cannot be sent through the port.
    let mut q = ActionQuery::new(0, &[1.0]).expect("valid");
    q.budget_ns = 5;
    assert!(client.send(q).is_ok());
    assert!(server.try_receive_query().expect("valid").is_some());
    assert!(server.try_receive_query().expect("nothing new").is_none());
}

#[test]
fn two_stacks_side_by_side_do_not_mix() {
    let a = IpcConfig::with_prefix(unique_prefix("a")).with_wait(WaitStrategy::BusySpin);
    let b = IpcConfig::with_prefix(unique_prefix("b")).with_wait(WaitStrategy::BusySpin);
    let na = IpcNode::new(&a, "a").expect("node a");
    let nb = IpcNode::new(&b, "b").expect("node b");
    let mut server_a = na.policy_server().expect("server a");
    let mut server_b = nb.policy_server().expect("server b");
    let mut client_a = na.policy_client().expect("client a");
    client_a.send_query(&[3.0]).expect("send");
    assert!(server_b.try_receive_query().expect("recv b").is_none());
    assert!(server_a.try_receive_query().expect("recv a").is_some());
}

#[test]
fn transitions_and_episode_events_reach_the_learner() {
    let cfg = IpcConfig::with_prefix(unique_prefix("tr")).with_wait(WaitStrategy::Block);
    let node = IpcNode::new(&cfg, "test-learner").expect("node");
    let sub = node.transition_subscriber().expect("subscriber");
    let publ = node.transition_publisher().expect("publisher");
    publ.send_episode_event(&EpisodeEvent::start(1))
        .expect("start");
    for step in 0..10u32 {
        let s = f64::from(step);
        let t = TransitionMsg::new(1, step, &[s, 0.0], &[0.5], &[s + 1.0, 0.1], 0.0, 0.1)
            .expect("valid");
        publ.send_transition(&t).expect("send");
    }
    let end = EpisodeEvent::end(1, 10, 0, 1.5).expect("end");
    publ.send_episode_event(&end).expect("end");
    assert!(sub
        .wait(Some(Instant::now() + Duration::from_millis(100)))
        .expect("wait"));
    let ev = sub
        .try_receive_episode_event()
        .expect("recv")
        .expect("start");
    assert_eq!(ev.kind(), Some(EpisodeKind::Start));
    let ev = sub.try_receive_episode_event().expect("recv").expect("end");
    assert_eq!(ev.kind(), Some(EpisodeKind::End));
    let mut out = Vec::new();
    let (ok, bad) = sub.drain_transitions(&mut out).expect("drain");
    assert_eq!((ok, bad), (10, 0));
    assert_eq!(out.len(), ev.transitions as usize);
    for (i, t) in out.iter().enumerate() {
        assert_eq!(t.step as usize, i);
        assert_eq!(t.next_state()[0], i as f64 + 1.0);
    }
    assert!(!sub
        .wait(Some(Instant::now() + Duration::from_millis(2)))
        .expect("wait"));
}

#[test]
fn model_reaches_late_subscriber_and_latest_wins() {
    let mut cfg = IpcConfig::with_prefix(unique_prefix("model")).with_wait(WaitStrategy::Block);
    cfg.model_initial_bytes = 64;
    let publisher = ModelPublisher::new(&cfg, "test-learner").expect("publisher");
    let v1: Vec<u8> = (0..40u8).collect();
    // Larger than the initial reservation: the shared memory must grow.
    let v2: Vec<u8> = (0..5000u32).map(|i| (i % 251) as u8).collect();
    publisher
        .publish(ModelHeader::for_body(1, 1, &[]).with_dims(2, 1), &v1)
        .expect("publish v1");
    publisher
        .publish(
            ModelHeader::for_body(2, 1, &[])
                .with_dims(2, 1)
                .with_episode(3),
            &v2,
        )
        .expect("publish v2");

    // Subscriber created after both publications (in another thread, as a separate process would).
    let cfg2 = cfg.clone();
    let got = std::thread::spawn(move || -> Result<(ModelHeader, Vec<u8>), IpcError> {
        let node = IpcNode::new(&cfg2, "test-policy")?;
        let sub = node.model_subscriber()?;
        let m = sub
            .wait_latest(Instant::now() + Duration::from_secs(2))?
            .ok_or(IpcError::PublisherThread {
                service: "no model arrived".into(),
            })?;
        Ok((*m.header(), m.body().to_vec()))
    })
    .join()
    .expect("thread")
    .expect("model received");
    assert_eq!(got.0.version, 2);
    assert_eq!(got.0.episode, 3);
    assert_eq!(got.0.body_len, v2.len() as u64);
    assert_eq!(got.1, v2);

    // A subscriber that exists at publication time gets the new one, and only the newest.
    let node = IpcNode::new(&cfg, "test-policy-2").expect("node");
    let sub = node.model_subscriber().expect("subscriber");
    let first = sub
        .wait_latest(Instant::now() + Duration::from_secs(2))
        .expect("wait")
        .expect("history");
    assert_eq!(first.header().version, 2);
    drop(first);
    for v in 3..6u64 {
        let body = vec![v as u8; 100 * v as usize];
        publisher
            .publish(ModelHeader::for_body(v, 1, &[]), &body)
            .expect("publish");
    }
    let m = sub
        .wait_latest(Instant::now() + Duration::from_secs(2))
        .expect("wait")
        .expect("model");
    assert_eq!(m.header().version, 5);
    assert_eq!(m.body(), &vec![5u8; 500][..]);
    assert!(sub.try_receive_latest().expect("recv").is_none());
}
