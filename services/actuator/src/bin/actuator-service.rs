//! actuator-service: the actuator of a robot's set as its own process (see
//! [`phototaxis_actuator::service`]).

fn main() {
    phototaxis_runtime::service::run::<phototaxis_actuator::service::ActuatorService>()
}
