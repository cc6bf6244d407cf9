//! watchdog-service: the watchdog of a robot's set as its own process (see
//! [`phototaxis_watchdog::service`]).

fn main() {
    phototaxis_runtime::service::run::<phototaxis_watchdog::service::WatchdogService>()
}
