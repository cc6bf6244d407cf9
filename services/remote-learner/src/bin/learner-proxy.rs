//! learner-proxy: the learner's slot of a robot whose learner runs on another host (see
//! [`phototaxis_remote_learner::proxy`]).

fn main() {
    phototaxis_runtime::service::run::<phototaxis_remote_learner::proxy::ProxyService>()
}
