//! The one shape of a service process. A service (sensor, learner, actuator, watchdog) is a
//! library type that says what it receives and sends ([`Service::Ports`]), how it starts
//! from the run's config or from the state it resumes ([`Service::new`]), what it does when
//! samples arrive or a tick is due ([`Service::on_wake`]) and what it leaves when it ends
//! ([`Service::finish`]); [`run`] is the process around it, the same for every service:
//! command line, logging, config, node, ports, ready report, wait loop, exit status. A
//! service's binary is one call of [`run`].

use std::fmt::Debug;

use clap::{CommandFactory, FromArgMatches};
use phototaxis_types::names::Role;

use crate::ipc::{IpcError, RobotIpc, Wakeable};
use crate::process::{exit_after, ServiceArgs, ServiceProcess};
use crate::wait::{wait_loop, LoopEnd, Next, Ticks};

/// A service of the set, run as its own process by [`run`].
pub trait Service: Sized {
    /// Its role in the set.
    const ROLE: Role;
    /// What `--help` says the process is.
    const ABOUT: &'static str;
    /// Command-line options beyond [`ServiceArgs`] ([`NoArgs`] for none).
    type Args: clap::Args + Debug;
    /// The ports it receives on and sends to.
    type Ports;

    /// Opens its ports on the robot's node.
    fn open(ipc: &RobotIpc) -> Result<Self::Ports, IpcError>;

    /// The inboxes whose samples wake it.
    fn inboxes(ports: &Self::Ports) -> Vec<&dyn Wakeable>;

    /// Builds the service from the run's config (`process.config`) and, after a respawn,
    /// from the state it resumes (`process.resume_state(args)`). It may send on its ports.
    fn new(
        process: &mut ServiceProcess,
        args: &ServiceArgs,
        extra: &Self::Args,
        ports: &Self::Ports,
    ) -> Self;

    /// When it wakes without a sample.
    fn ticks(&self) -> Ticks {
        Ticks::Never
    }

    /// Whether it is ready once built (a learner that takes over is ready only once it has
    /// its predecessor's state, and reports it itself).
    fn ready_at_start(&self) -> bool {
        true
    }

    /// Handles whatever arrived on its inboxes; `ticked` when a tick is due.
    fn on_wake(&mut self, process: &mut ServiceProcess, ports: &Self::Ports, ticked: bool) -> Next;

    /// What it sends or writes once its loop has ended.
    fn finish(&mut self, _process: &ServiceProcess, _ports: &Self::Ports, _end: &LoopEnd) {}
}

/// No options beyond [`ServiceArgs`].
#[derive(Debug, Clone, Copy, clap::Args)]
pub struct NoArgs {}

#[derive(Debug, clap::Parser)]
struct Cli<A: clap::Args> {
    #[command(flatten)]
    service: ServiceArgs,
    #[command(flatten)]
    extra: A,
}

/// Runs service `S` as this process, until the launcher's stop, SIGTERM, SIGINT or a
/// fatal error, and exits with the status that says which (see [`phototaxis_types::exit`]).
pub fn run<S: Service>() -> ! {
    let matches = Cli::<S::Args>::command().about(S::ABOUT).get_matches();
    let cli = Cli::<S::Args>::from_arg_matches(&matches).unwrap_or_else(|e| e.exit());
    let mut process = ServiceProcess::start(S::ROLE, &cli.service);
    let ports = process.ipc(S::open(&process.ipc));
    let mut service = S::new(&mut process, &cli.service, &cli.extra, &ports);
    if service.ready_at_start() {
        process.report_ready();
    }
    let inboxes = S::inboxes(&ports);
    let (ticks, wait) = (service.ticks(), process.wait_settings());
    let end = wait_loop(&inboxes, ticks, wait, |ticked| {
        service.on_wake(&mut process, &ports, ticked)
    });
    service.finish(&process, &ports, &end);
    process.report_stopping();
    exit_after(S::ROLE, end)
}

/// The loop's next step after a service drained its inboxes: an error ends it, then the
/// launcher's stop; otherwise it waits for more.
pub fn next_after(error: Option<IpcError>, stop: bool) -> Next {
    match error {
        Some(e) => Next::End(LoopEnd::Failed(e.to_string())),
        None if stop => Next::End(LoopEnd::Finished),
        None => Next::Wait,
    }
}
