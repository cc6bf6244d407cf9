//! The `zenoh-gateway` process of a robot (see `phototaxis_gateway::gateway`).

use clap::Parser;
use phototaxis_gateway::gateway::{self, GatewayArgs};
use phototaxis_types::exit;

fn main() {
    let args = GatewayArgs::parse();
    phototaxis_runtime::process::init_logging(phototaxis_gateway::session::LOG_FILTER);
    let prepared = match gateway::prepare(&args) {
        Ok(prepared) => prepared,
        Err(e) => {
            tracing::error!("{e:#}");
            std::process::exit(exit::BAD_CONFIG);
        }
    };
    if let Err(e) = gateway::run(prepared) {
        tracing::error!("{e:#}");
        std::process::exit(exit::RUNTIME_FAILURE);
    }
}
