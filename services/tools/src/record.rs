//! `phototaxis record`: a process that subscribes to every data stream of a running robot and
//! writes each sample, with its timestamps, to an MCAP file (the robotics log format that
//! Foxglove and the ROS 2 tools open): one channel per stream, JSON messages with a declared
//! JSON Schema. It ends on Ctrl-C or when the robot's set shuts down, with the file finished
//! (summary and indexes written), and reports how many samples it wrote per stream, any it
//! could not write, and any step it did not see (a gap in a stream's sequence numbers).

use std::cell::RefCell;
use std::collections::BTreeMap;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use anyhow::{anyhow, bail, Context, Result};
use phototaxis_runtime::ipc::{Inbox, RobotIpc, Wakeable};
use phototaxis_runtime::wait::{wait_loop, LoopEnd, Next, Ticks};
use phototaxis_types::config::{WaitMode, WaitSettings};
use phototaxis_types::payloads::{
    Action, EpisodeEvent, EpisodeSummary, LearnerState, Message, MotorCommand, RawFrame,
    SafetyState, SensorSample,
};

use crate::inspect::ToolSession;

#[derive(Debug, clap::Args)]
pub struct RecordArgs {
    /// The running robot's name.
    #[arg(long, default_value = "robot1")]
    pub robot: String,
    /// The MCAP file to write (replaced if it exists).
    #[arg(long, value_name = "FILE.mcap")]
    pub out: PathBuf,
    /// The run's resolved config (its run folder's config.toml), kept in the file for
    /// `phototaxis replay`.
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
}

/// A recorded stream's payload: its stamp, and how to tell a step it did not see.
trait Recorded: Message + serde::Serialize {
    /// When the sample was published (the publisher's monotonic clock).
    fn stamp_ns(&self) -> u64;

    /// The step this sample belongs to, on streams that carry one sample per step.
    fn step(&self) -> Option<u64> {
        None
    }
}

macro_rules! recorded {
    (per step: $($stepped:ty),*; unsequenced: $($other:ty),* $(,)?) => {
        $(impl Recorded for $stepped {
            fn stamp_ns(&self) -> u64 {
                self.stamp_ns
            }
            fn step(&self) -> Option<u64> {
                Some(self.seq)
            }
        })*
        $(impl Recorded for $other {
            fn stamp_ns(&self) -> u64 {
                self.stamp_ns
            }
        })*
    };
}

// Safety states come on change, summaries per episode, learner states every
// `learner.state_every_steps`: no step sequence to check.
recorded! {
    per step: RawFrame, SensorSample, Action, MotorCommand, EpisodeEvent;
    unsequenced: SafetyState, EpisodeSummary, LearnerState,
}

/// Where a robot's streams go: an MCAP file (`record`) or the Foxglove WebSocket server
/// (`view`). Messages are JSON, one channel per stream, declared with a JSON Schema.
pub(crate) trait Sink {
    /// Declares the channel `topic` of `schema_name` messages; returns its id.
    fn declare(&mut self, topic: &str, schema_name: &str, schema: &[u8]) -> Result<u16>;
    /// False while nobody reads `channel` (its samples are then not even encoded).
    fn wants(&self, _channel: u16) -> bool {
        true
    }
    /// Writes one message; times are nanoseconds (`log_time` the wall clock at receipt,
    /// `publish_time` the sample's own stamp).
    fn write(
        &mut self,
        channel: u16,
        sequence: u32,
        log_time: u64,
        publish_time: u64,
        json: &[u8],
    ) -> Result<()>;
}

/// What was recorded of one stream.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct StreamCount {
    pub written: u64,
    /// Samples that could not be encoded or written.
    pub failed: u64,
    /// Steps between two recorded samples that were never seen (None: not checked).
    pub gaps: Option<u64>,
}

/// What a recording holds, per stream (the channel's topic).
pub type RecordReport = BTreeMap<String, StreamCount>;

/// One stream being recorded (its state in a cell: the wait loop holds the inboxes while
/// samples are written).
struct Channel<T: Recorded> {
    inbox: Inbox<T>,
    topic: String,
    state: RefCell<ChannelState>,
}

#[derive(Default)]
struct ChannelState {
    id: Option<u16>,
    last_step: Option<u64>,
    count: StreamCount,
}

/// The JSON Schema of a payload, from the JSON of one of its samples (every field is a
/// number or an array of numbers).
fn json_schema(name: &str, example: &serde_json::Value) -> serde_json::Value {
    fn of(value: &serde_json::Value) -> serde_json::Value {
        match value {
            serde_json::Value::Array(items) => serde_json::json!({
                "type": "array",
                "items": items.first().map_or(serde_json::json!({}), of),
                "minItems": items.len(),
                "maxItems": items.len(),
            }),
            serde_json::Value::Object(fields) => serde_json::json!({
                "type": "object",
                "properties": fields.iter().map(|(k, v)| (k.clone(), of(v))).collect::<serde_json::Map<_, _>>(),
                "required": fields.keys().collect::<Vec<_>>(),
            }),
            serde_json::Value::Number(n) if n.is_f64() => serde_json::json!({"type": "number"}),
            serde_json::Value::Number(_) => serde_json::json!({"type": "integer"}),
            // A NaN (e.g. a real robot's unknown pose) is written as null.
            serde_json::Value::Null => serde_json::json!({"type": ["number", "null"]}),
            _ => serde_json::json!({}),
        }
    }
    let mut schema = of(example);
    schema["title"] = serde_json::Value::String(name.to_string());
    schema["$schema"] = "https://json-schema.org/draft/2020-12/schema".into();
    schema
}

pub(crate) fn wall_clock_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}

type McapWriter = mcap::Writer<BufWriter<std::fs::File>>;

impl Sink for McapWriter {
    fn declare(&mut self, topic: &str, schema_name: &str, schema: &[u8]) -> Result<u16> {
        let schema_id = self.add_schema(schema_name, "jsonschema", schema)?;
        Ok(self.add_channel(schema_id, topic, "json", &BTreeMap::new())?)
    }

    fn write(
        &mut self,
        channel: u16,
        sequence: u32,
        log_time: u64,
        publish_time: u64,
        json: &[u8],
    ) -> Result<()> {
        let header = mcap::records::MessageHeader {
            channel_id: channel,
            sequence,
            log_time,
            publish_time,
        };
        Ok(self.write_to_known_channel(&header, json)?)
    }
}

impl<T: Recorded> Channel<T> {
    fn open(ipc: &RobotIpc, robot: &str) -> Result<Self> {
        Ok(Self {
            inbox: ipc.recording_inbox::<T>()?,
            topic: format!("/{robot}/{}", T::STREAM.as_str()),
            state: RefCell::default(),
        })
    }

    /// Writes everything that arrived, showing each sample to `seen` as well; the channel is
    /// declared with its first sample (its JSON Schema is drawn from it).
    fn forward(&self, sink: &mut dyn Sink, mut seen: impl FnMut(&T)) -> Result<()> {
        let (inbox, topic) = (&self.inbox, &self.topic);
        let mut state = self.state.borrow_mut();
        let ChannelState {
            id,
            last_step,
            count,
        } = &mut *state;
        let mut failure: Option<anyhow::Error> = None;
        inbox.drain(|sample| {
            let log_time = wall_clock_ns();
            seen(sample);
            if let Some(step) = sample.step() {
                let gaps = count.gaps.get_or_insert(0);
                if let Some(last) = *last_step {
                    // A resent frame repeats its step and a new run counts on: only a step
                    // skipped forward is a gap.
                    *gaps += step.saturating_sub(last + 1);
                }
                if last_step.is_none_or(|last| step > last) {
                    *last_step = Some(step);
                }
            }
            let written = (|| -> Result<bool> {
                let channel = match *id {
                    Some(channel) => channel,
                    None => {
                        let name = std::any::type_name::<T>()
                            .rsplit("::")
                            .next()
                            .unwrap_or("payload");
                        let example = serde_json::to_value(sample)
                            .map_err(|e| anyhow!("{topic}: cannot encode: {e}"))?;
                        let schema = json_schema(name, &example).to_string();
                        let channel = sink.declare(topic, name, schema.as_bytes())?;
                        *id = Some(channel);
                        channel
                    }
                };
                if !sink.wants(channel) {
                    return Ok(false);
                }
                let json = serde_json::to_vec(sample)
                    .map_err(|e| anyhow!("{topic}: cannot encode: {e}"))?;
                let sequence = count.written as u32;
                sink.write(channel, sequence, log_time, sample.stamp_ns(), &json)?;
                Ok(true)
            })();
            match written {
                Ok(true) => count.written += 1,
                Ok(false) => (),
                Err(e) => {
                    count.failed += 1;
                    failure.get_or_insert(e);
                }
            }
        })?;
        if let Some(e) = failure {
            tracing::warn!("{e:#}");
        }
        Ok(())
    }
}

/// A robot's data streams, each on its own channel.
pub(crate) struct Channels {
    frame: Channel<RawFrame>,
    sample: Channel<SensorSample>,
    action: Channel<Action>,
    motor: Channel<MotorCommand>,
    safety: Channel<SafetyState>,
    episode: Channel<EpisodeEvent>,
    summary: Channel<EpisodeSummary>,
    learner_state: Channel<LearnerState>,
}

impl Channels {
    pub(crate) fn open(ipc: &RobotIpc, robot: &str) -> Result<Self> {
        Ok(Self {
            frame: Channel::open(ipc, robot)?,
            sample: Channel::open(ipc, robot)?,
            action: Channel::open(ipc, robot)?,
            motor: Channel::open(ipc, robot)?,
            safety: Channel::open(ipc, robot)?,
            episode: Channel::open(ipc, robot)?,
            summary: Channel::open(ipc, robot)?,
            learner_state: Channel::open(ipc, robot)?,
        })
    }

    pub(crate) fn wakeables(&self) -> [&dyn Wakeable; 8] {
        [
            &self.frame.inbox,
            &self.sample.inbox,
            &self.action.inbox,
            &self.motor.inbox,
            &self.safety.inbox,
            &self.episode.inbox,
            &self.summary.inbox,
            &self.learner_state.inbox,
        ]
    }

    /// Writes everything that arrived to `sink`; every frame is shown to `on_frame` too.
    pub(crate) fn forward(
        &self,
        sink: &mut dyn Sink,
        on_frame: impl FnMut(&RawFrame),
    ) -> Result<()> {
        self.frame.forward(sink, on_frame)?;
        self.sample.forward(sink, |_| ())?;
        self.action.forward(sink, |_| ())?;
        self.motor.forward(sink, |_| ())?;
        self.safety.forward(sink, |_| ())?;
        self.episode.forward(sink, |_| ())?;
        self.summary.forward(sink, |_| ())?;
        self.learner_state.forward(sink, |_| ())
    }

    pub(crate) fn report(&self) -> RecordReport {
        let mut report = RecordReport::new();
        let mut add = |topic: &str, state: &RefCell<ChannelState>| {
            report.insert(topic.to_string(), state.borrow().count.clone());
        };
        add(&self.frame.topic, &self.frame.state);
        add(&self.sample.topic, &self.sample.state);
        add(&self.action.topic, &self.action.state);
        add(&self.motor.topic, &self.motor.state);
        add(&self.safety.topic, &self.safety.state);
        add(&self.episode.topic, &self.episode.state);
        add(&self.summary.topic, &self.summary.state);
        add(&self.learner_state.topic, &self.learner_state.state);
        report
    }
}

/// How often the recorder looks whether the robot still runs.
const LIVENESS_EVERY: Duration = Duration::from_millis(200);

/// Records `args.robot` into `args.out` until Ctrl-C or the robot's set ends; the file is
/// complete and indexed either way.
pub fn record(args: &RecordArgs) -> Result<RecordReport> {
    let robot = &args.robot;
    let session = ToolSession::open(robot, "record")?;
    let channels = Channels::open(session.ipc(), robot)?;
    let file = create(&args.out)?;
    // Subscribed from here on: a launcher that started this recorder may start its set.
    println!("recording {robot} to {}", args.out.display());
    let _ = std::io::Write::flush(&mut std::io::stdout());
    let mut writer = mcap::Writer::new(BufWriter::new(file))
        .with_context(|| format!("cannot start {}", args.out.display()))?;
    if let Some(config) = &args.config {
        let text = std::fs::read_to_string(config)
            .with_context(|| format!("cannot read {}", config.display()))?;
        writer.write_metadata(&mcap::records::Metadata {
            name: crate::replay::CONFIG_METADATA.into(),
            metadata: BTreeMap::from([(crate::replay::CONFIG_KEY.to_string(), text)]),
        })?;
    }
    let mut failure = None;
    // Polls while samples come (keeps up with a lockstep set), blocks when the robot idles.
    let wait = WaitSettings {
        mode: WaitMode::Adaptive,
        spin: Duration::from_micros(200),
        wake: phototaxis_types::config::IpcConfig::default().wake,
    };
    let wakeables = channels.wakeables();
    let end = wait_loop(&wakeables, Ticks::Every(LIVENESS_EVERY), wait, |ticked| {
        if let Err(e) = channels.forward(&mut writer, |_| ()) {
            failure = Some(e);
            return Next::End(LoopEnd::Finished);
        }
        if ticked && !session.robot_running() {
            return Next::End(LoopEnd::Finished);
        }
        Next::Wait
    });
    // What arrived while the loop ended still goes in.
    let last = channels.forward(&mut writer, |_| ());
    writer
        .finish()
        .with_context(|| format!("cannot finish {}", args.out.display()))?;
    if let Some(e) = failure.or(last.err()) {
        return Err(e);
    }
    if let LoopEnd::Failed(e) = end {
        bail!("recording {robot}: {e}");
    }
    Ok(channels.report())
}

fn create(path: &Path) -> Result<std::fs::File> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    }
    std::fs::File::create(path).with_context(|| format!("cannot create {}", path.display()))
}

/// The report as the command prints it.
pub fn describe(report: &RecordReport, path: &Path) -> String {
    let mut text = format!("{}:\n", path.display());
    for (topic, c) in report {
        let gaps = c.gaps.map_or("not checked".to_string(), |g| g.to_string());
        text += &format!(
            "  {topic:<28} {:>8} messages, {} not written, steps not seen: {gaps}\n",
            c.written, c.failed
        );
    }
    text.trim_end().to_string()
}
