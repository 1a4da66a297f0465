//! The runtime on real DDS, in one process: typed and raw topics, /rosout forwarding.
//! Runs inside `../shared/tools/netns-run` (the test command does).

use std::time::Duration;

use futures::StreamExt;
use tdp_msgs::rcl_interfaces::msg::Log;
use tdp_msgs::std_msgs::msg::String as RosString;
use tdp_msgs::RosMessage;
use tdp_node::{logging, NodeRuntime, NodeSettings};
use tdp_rosbag::QosProfile;

fn require_netns() {
    assert_eq!(
        std::env::var("TDP_NETNS").as_deref(),
        Ok("1"),
        "DDS tests must run inside ../shared/tools/netns-run"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn logs_reach_rosout_and_raw_meets_typed() {
    require_netns();
    let sink = logging::init();
    let settings = |name: &str| NodeSettings {
        domain_id: Some(21),
        ..NodeSettings::named(name)
    };
    let mut talker = NodeRuntime::start_with_logging(settings("talker"), Some(&sink)).unwrap();
    let mut listener = NodeRuntime::start(NodeSettings {
        rosout: false,
        ..settings("listener")
    })
    .unwrap();

    // /rosout is reliable + transient-local in ROS 2.
    let rosout_qos = QosProfile {
        depth: 100,
        ..tdp_node::qos::latched()
    };
    let rosout = listener
        .raw_subscription("/rosout", &Log::type_name(), rosout_qos)
        .unwrap();
    let chatter = listener
        .raw_subscription(
            "/chatter",
            &RosString::type_name(),
            QosProfile::ros_default(),
        )
        .unwrap();
    let publisher = talker
        .publisher::<RosString>("/chatter", QosProfile::ros_default())
        .unwrap();
    assert!(!listener
        .wait_for_writers("/chatter", Duration::from_secs(10))
        .await
        .is_empty());
    tokio::time::sleep(Duration::from_millis(500)).await;

    let mut logs = std::pin::pin!(rosout.as_async_stream());
    let mut texts = std::pin::pin!(chatter.as_async_stream());
    let deadline = tokio::time::Instant::now() + Duration::from_secs(20);
    let (mut got_log, mut got_text) = (false, false);
    while !(got_log && got_text) && tokio::time::Instant::now() < deadline {
        // Only records from our own crates go to /rosout; pose as one.
        tracing::info!(target: "tdp_node::test", "hello from the talker");
        publisher
            .publish(RosString {
                data: "typed → raw".into(),
            })
            .unwrap();
        tokio::select! {
            Some(Ok(s)) = logs.next() => {
                let log: Log = tdp_msgs::cdr::decode(&s.into_value().payload).unwrap();
                if log.msg == "hello from the talker" {
                    assert_eq!((log.level, log.name.as_str()), (Log::INFO, "talker"));
                    got_log = true;
                }
            }
            Some(Ok(s)) = texts.next() => {
                let text: RosString = tdp_msgs::cdr::decode(&s.into_value().payload).unwrap();
                assert_eq!(text.data, "typed → raw");
                got_text = true;
            }
            _ = tokio::time::sleep(Duration::from_millis(200)) => {}
        }
    }
    assert!(
        got_text,
        "the raw subscription received the typed publisher's message"
    );
    assert!(got_log, "the log record arrived on /rosout");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn use_sim_time_follows_clock() {
    use tdp_msgs::builtin_interfaces::msg::Time;
    use tdp_msgs::rosgraph_msgs::msg::Clock;
    require_netns();
    let settings = |name: &str, sim: bool| NodeSettings {
        domain_id: Some(22),
        use_sim_time: sim,
        rosout: false,
        ..NodeSettings::named(name)
    };
    let follower = NodeRuntime::start(settings("follower", true)).unwrap();
    let wall = NodeRuntime::start(settings("wall_clock", false)).unwrap();
    let mut sim = NodeRuntime::start(settings("sim", false)).unwrap();
    let clock = sim
        .publisher::<Clock>("/clock", QosProfile::ros_default())
        .unwrap();
    let sim_ns = 42_000_000_005i64;
    let follower_clock = follower.clock();
    assert!(follower_clock.is_simulated() && !wall.clock().is_simulated());
    let publish_until_followed = async {
        let deadline = tokio::time::Instant::now() + Duration::from_secs(15);
        while follower_clock.now_ns() != sim_ns && tokio::time::Instant::now() < deadline {
            clock
                .publish(Clock {
                    clock: Time {
                        sec: 42,
                        nanosec: 5,
                    },
                })
                .unwrap();
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    };
    tokio::select! {
        () = follower.follow_clock() => unreachable!("follow_clock never ends"),
        () = publish_until_followed => {}
    }
    assert_eq!(
        follower.node.time_now().to_nanos(),
        sim_ns,
        "use_sim_time: time is the last /clock"
    );
    assert_eq!(
        follower_clock.now_ns(),
        sim_ns,
        "the node's RosClock follows it"
    );
    assert!(
        wall.node.time_now().to_nanos() > 1_700_000_000_000_000_000
            && wall.clock().now_ns() > 1_700_000_000_000_000_000,
        "without it: the system clock"
    );
}

/// `node.qos` overrides the QoS a node's code asks for, on every publisher and
/// subscription (what a peer discovers is what DDS was given).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_config_qos_of_a_topic_replaces_the_one_in_the_code() {
    use tdp_node::QosSpec;
    use tdp_rosbag::Reliability;
    require_netns();
    let settings = |name: &str| NodeSettings {
        domain_id: Some(23),
        rosout: false,
        ..NodeSettings::named(name)
    };
    let mut overridden = settings("overridden");
    overridden
        .qos
        .insert("/probe_a".into(), QosSpec(QosProfile::sensor_data()));
    let mut talker = NodeRuntime::start(overridden).unwrap();
    let listener = NodeRuntime::start(settings("listener")).unwrap();
    let _a = talker
        .publisher::<RosString>("/probe_a", QosProfile::ros_default())
        .unwrap();
    let _b = talker
        .publisher::<RosString>("/probe_b", QosProfile::ros_default())
        .unwrap();
    let reliability = |topic: &'static str| {
        let listener = &listener;
        async move {
            let found = listener
                .wait_for_writers(topic, Duration::from_secs(15))
                .await;
            assert_eq!(found.len(), 1, "{topic}: {found:?}");
            found[0].qos.reliability
        }
    };
    assert_eq!(reliability("/probe_a").await, Reliability::BestEffort);
    assert_eq!(reliability("/probe_b").await, Reliability::Reliable);
}
