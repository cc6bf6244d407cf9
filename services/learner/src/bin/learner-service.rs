//! learner-service: the learner of a robot's set as its own process (see
//! [`phototaxis_learner::service`]).

fn main() {
    phototaxis_runtime::service::run::<phototaxis_learner::service::LearnerService>()
}
