//! sensor-service: the sensor of a robot's set as its own process (see
//! [`phototaxis_sensor::service`]).

fn main() {
    phototaxis_runtime::service::run::<phototaxis_sensor::service::SensorService>()
}
