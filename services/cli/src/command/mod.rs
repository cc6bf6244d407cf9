//! The verbs of the `phototaxis` command, one module each: its options and its `execute`.

pub mod bench;
pub mod chaos;
pub mod echo;
pub mod experiment;
pub mod fleet;
pub mod kill;
pub mod learner;
pub mod list;
pub mod plot;
pub mod record;
pub mod replay;
pub mod run;
pub mod status;
pub mod stop;
pub mod swap_learner;
pub mod top;
pub mod up;
pub mod view;
