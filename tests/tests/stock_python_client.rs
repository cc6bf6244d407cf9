//! A stock iceoryx2 client in Python — the `iceoryx2` package alone, with its own ctypes
//! structures, not the project's package — takes part in a set: it publishes sensor samples
//! and notifies, as iceoryx2's examples do, and a running `learner-service` answers every one
//! of them in each wait mode and wake-up; the client's subscribers see the actions and the
//! learner's states.

use std::process::Stdio;
use std::time::Duration;

use nix::sys::signal::{kill, Signal};
use nix::unistd::Pid;
use phototaxis_system_tests::*;
use phototaxis_types::names;

const BOUND: Duration = Duration::from_secs(60);

/// Publishes `count` samples one at a time, each once the answer to the one before came (it
/// stops at the first left unanswered for 2 s), and prints what it got back as JSON.
const STOCK_CLIENT: &str = r#"
import ctypes, json, sys, time
import iceoryx2 as iox2

prefix, robot, count = sys.argv[1], sys.argv[2], int(sys.argv[3])

class SensorSample(ctypes.Structure):
    _fields_ = [("seq", ctypes.c_uint64), ("stamp_ns", ctypes.c_uint64),
                ("frame_stamp_ns", ctypes.c_uint64), ("readings", ctypes.c_double * 3),
                ("inputs", ctypes.c_double * 3), ("episode", ctypes.c_uint32),
                ("flags", ctypes.c_uint32), ("run", ctypes.c_uint32),
                ("reserved", ctypes.c_uint32)]
    @staticmethod
    def type_name():
        return "phototaxis::SensorSample::v2"

class Action(ctypes.Structure):
    _fields_ = [("seq", ctypes.c_uint64), ("stamp_ns", ctypes.c_uint64),
                ("sample_stamp_ns", ctypes.c_uint64), ("generation", ctypes.c_uint64),
                ("action", ctypes.c_uint32), ("flags", ctypes.c_uint32)]
    @staticmethod
    def type_name():
        return "phototaxis::Action::v1"

config = iox2.config.default()
config.global_cfg.prefix = iox2.FileName.new(prefix)
node = iox2.NodeBuilder.new().config(config).create(iox2.ServiceType.Ipc)
def service(stream):
    return iox2.ServiceName.new(f"phototaxis/{robot}/{stream}")
samples = node.service_builder(service("sample")).publish_subscribe(SensorSample).open()
publisher = samples.publisher_builder().create()
notifier = node.service_builder(service("sample")).event().open().notifier_builder().create()
actions = node.service_builder(service("action")).publish_subscribe(Action).open() \
    .subscriber_builder().create()
listener = node.service_builder(service("action")).event().open().listener_builder().create()
waitset = iox2.WaitSetBuilder.new().create(iox2.ServiceType.Ipc)
guard = waitset.attach_notification(listener)

# A sample sent before the learner subscribed would be lost: wait for its subscriber.
deadline = time.monotonic() + 30
while samples.dynamic_config.number_of_subscribers == 0 and time.monotonic() < deadline:
    time.sleep(0.01)
answers, latencies_us = [], []
for seq in range(1, count + 1):
    sample = SensorSample(seq=seq, stamp_ns=time.monotonic_ns(), episode=1)
    sample.readings[:] = sample.inputs[:] = [40.0 + seq % 7, 60.0, 45.0]
    sent = time.perf_counter()
    publisher.send_copy(sample)
    notifier.notify()
    deadline = sent + 2.0
    got = None
    while got is None and time.perf_counter() < deadline:
        waitset.wait_and_process_with_timeout(iox2.Duration.from_millis(100))
        listener.try_wait()
        while True:
            received = actions.receive()
            if received is None:
                break
            action = received.payload().contents
            answers.append([action.seq, action.action])
            if action.seq == seq:
                got = time.perf_counter()
            received.delete()
    if got is None:
        break  # one unanswered sample is enough to fail
    latencies_us.append((got - sent) * 1e6)
latencies_us.sort()
print(json.dumps({"answers": answers,
                  "median_us": latencies_us[len(latencies_us) // 2] if latencies_us else None}))
"#;

#[test]
fn a_stock_python_publisher_is_answered_in_every_wait_mode_and_wake_up() {
    let modes = [
        ("block", "event"),
        ("block", "futex"),
        ("yield", "event"),
        ("adaptive", "event"),
        ("adaptive", "futex"),
    ];
    let mut report = Vec::new();
    for (wait, wake) in modes {
        let robot = unique_robot(&format!("stock-{wait}-{wake}"));
        let prefix = names::default_prefix(&robot);
        let dir = tempfile::tempdir().expect("temp dir");
        let config = dir.path().join("config.toml");
        std::fs::write(
            &config,
            format!("robot = {robot:?}\n[ipc]\nwait = {wait:?}\nwake = {wake:?}\n"),
        )
        .expect("write the config");
        let mut learner = std::process::Command::new(bin("learner-service"));
        learner.arg("--config").arg(&config).stderr(Stdio::piped());
        let mut learner = spawn_tied(learner, Signal::SIGTERM).expect("start learner-service");
        let up = wait_until(BOUND, || {
            phototaxis_runtime::ipc::alive_nodes(&robot, &prefix)
                .is_ok_and(|nodes| nodes.iter().any(|(name, _)| name.ends_with("/learner")))
        });
        assert!(up, "{wait}/{wake}: learner-service did not come up");
        let out = python3()
            .arg("-c")
            .arg(STOCK_CLIENT)
            .args([prefix.as_str(), robot.as_str(), "200"])
            .output()
            .expect("run python3");
        let _ = kill(Pid::from_raw(learner.id() as i32), Signal::SIGTERM);
        let ended = wait_until(BOUND, || matches!(learner.try_wait(), Ok(Some(_))));
        assert!(
            ended,
            "{wait}/{wake}: learner-service did not end on SIGTERM"
        );
        phototaxis_runtime::ipc::remove_leftover_files(&prefix);
        let stdout = String::from_utf8_lossy(&out.stdout);
        assert!(
            out.status.success(),
            "{wait}/{wake}: the stock client failed: {stdout}\n{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let doc: serde_json::Value =
            serde_json::from_str(stdout.trim()).expect("the client's JSON");
        let seqs: Vec<u64> = doc["answers"]
            .as_array()
            .expect("answers")
            .iter()
            .map(|a| a[0].as_u64().expect("seq"))
            .collect();
        assert_eq!(
            seqs,
            (1..=200).collect::<Vec<u64>>(),
            "{wait}/{wake}: every sample answered once, in order"
        );
        report.push(format!("{wait}/{wake}: median {} us", doc["median_us"]));
    }
    eprintln!(
        "stock Python client, sample -> action: {}",
        report.join(", ")
    );
}
