//! `phototaxis record`: a process that subscribes to every data stream of a running robot and
//! writes each sample, with its timestamps, to an MCAP file (the robotics log format that
//! Foxglove and the ROS 2 tools open): one channel per stream, JSON messages with a declared
//! JSON Schema. It ends on Ctrl-C or when the robot's set shuts down, with the file finished
//! (summary and indexes written), and reports how many samples it wrote per stream, any it
//! could not write, and any step it did not see (a gap in a stream's sequence numbers).

use std::cell::RefCell;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::{bail, Context, Result};
use phototaxis_recording::writer::{self, wall_clock_ns, ChannelWriter, Sink};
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
    state: RefCell<ChannelState>,
}

struct ChannelState {
    writer: ChannelWriter,
    last_step: Option<u64>,
    count: StreamCount,
}

impl<T: Recorded> Channel<T> {
    fn open(ipc: &RobotIpc, robot: &str) -> Result<Self> {
        let topic = format!("/{robot}/{}", T::STREAM.as_str());
        Ok(Self {
            inbox: ipc.recording_inbox::<T>()?,
            state: RefCell::new(ChannelState {
                writer: ChannelWriter::new(topic),
                last_step: None,
                count: StreamCount::default(),
            }),
        })
    }

    /// Writes everything that arrived, showing each sample to `seen` as well; the channel is
    /// declared with its first sample (its JSON Schema is drawn from it).
    fn forward(&self, sink: &mut dyn Sink, mut seen: impl FnMut(&T)) -> Result<()> {
        let mut state = self.state.borrow_mut();
        let ChannelState {
            writer,
            last_step,
            count,
        } = &mut *state;
        let mut failure: Option<anyhow::Error> = None;
        self.inbox.drain(|sample| {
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
            let sequence = count.written as u32;
            match writer.write(sink, sequence, log_time, sample.stamp_ns(), sample) {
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
        let mut add = |state: &RefCell<ChannelState>| {
            let state = state.borrow();
            report.insert(state.writer.topic().to_string(), state.count.clone());
        };
        add(&self.frame.state);
        add(&self.sample.state);
        add(&self.action.state);
        add(&self.motor.state);
        add(&self.safety.state);
        add(&self.episode.state);
        add(&self.summary.state);
        add(&self.learner_state.state);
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
    let config = args
        .config
        .as_ref()
        .map(|file| {
            std::fs::read_to_string(file).with_context(|| format!("cannot read {}", file.display()))
        })
        .transpose()?;
    let mut writer = writer::create(&args.out, config.as_deref())?;
    // Subscribed from here on: a launcher that started this recorder may start its set.
    println!("recording {robot} to {}", args.out.display());
    let _ = std::io::Write::flush(&mut std::io::stdout());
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
