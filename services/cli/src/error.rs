//! Why a command failed, and the exit status that says so: the one place where failures
//! become statuses of the contract in [`phototaxis_types::exit`].

use std::fmt::Display;

use phototaxis_types::exit;

/// How a command did not succeed.
#[derive(Debug)]
pub enum Failure {
    /// A command-line value or config file that cannot work as given; retrying will not help.
    BadInput(String),
    /// Anything else that went wrong while doing the work (also a refused request).
    Runtime(String),
    /// The run ended and at least one of its checks failed; stdout already says which.
    ChecksFailed,
    /// Ctrl-C ended the run after a clean shutdown; stdout already says so.
    Interrupted,
}

impl Failure {
    pub fn bad_input(message: impl Display) -> Self {
        Failure::BadInput(message.to_string())
    }

    pub fn runtime(message: impl Display) -> Self {
        Failure::Runtime(message.to_string())
    }

    /// The status the process exits with.
    pub fn exit_code(&self) -> i32 {
        match self {
            Failure::BadInput(_) => exit::BAD_CONFIG,
            Failure::Runtime(_) => exit::RUNTIME_FAILURE,
            Failure::ChecksFailed => exit::CHECK_FAILED,
            Failure::Interrupted => exit::INTERRUPTED,
        }
    }

    /// What stderr still has to be told.
    fn message(&self) -> Option<&str> {
        match self {
            Failure::BadInput(message) | Failure::Runtime(message) => Some(message),
            Failure::ChecksFailed | Failure::Interrupted => None,
        }
    }
}

/// Reports a command's failure on stderr and gives the status to exit with.
pub fn exit_status(result: Result<(), Failure>) -> i32 {
    match result {
        Ok(()) => exit::OK,
        Err(failure) => {
            if let Some(message) = failure.message() {
                eprintln!("phototaxis: error: {message}");
            }
            failure.exit_code()
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_failure_has_its_contract_status() {
        assert_eq!(Failure::bad_input("x").exit_code(), 2);
        assert_eq!(Failure::runtime("x").exit_code(), 4);
        assert_eq!(Failure::ChecksFailed.exit_code(), 1);
        assert_eq!(Failure::Interrupted.exit_code(), 130);
        assert_eq!(exit_status(Ok(())), 0);
    }
}
