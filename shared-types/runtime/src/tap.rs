//! A tap on a stream: its newest sample, read without being woken by it.

use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use phototaxis_types::payloads::Message;

use crate::ipc::{IpcError, RobotIpc, RECORDING_BUFFER};

/// Reads a stream without being woken by it: the launcher keeps the newest sample of each
/// process's output stream this way (for status ages and resume files) at no cost to the
/// hot path, since no listener is notified for it.
#[derive(Debug)]
pub struct Tap<T: Message> {
    subscriber: Subscriber<ipc::Service, T, ()>,
    latest: Option<T>,
}

impl<T: Message> Tap<T> {
    /// Takes in what arrived since the last poll; returns the newest sample seen so far.
    pub fn poll(&mut self) -> Option<&T> {
        self.poll_each(|_| {})
    }

    pub fn latest(&self) -> Option<&T> {
        self.latest.as_ref()
    }

    /// Like [`Tap::poll`], handing every new sample to `on_sample`, oldest first.
    pub fn poll_each(&mut self, mut on_sample: impl FnMut(&T)) -> Option<&T> {
        while let Ok(Some(sample)) = self.subscriber.receive() {
            on_sample(&sample);
            self.latest = Some(*sample);
        }
        self.latest.as_ref()
    }
}

impl RobotIpc {
    /// A [`Tap`] on the stream of `T`.
    pub fn tap<T: Message>(&self) -> Result<Tap<T>, IpcError> {
        let subscriber = self.subscriber::<T>()?;
        Ok(Tap {
            subscriber,
            latest: None,
        })
    }

    /// A [`Tap`] that holds [`RECORDING_BUFFER`] samples between polls, for an observer that
    /// keeps every sample (a test's log of frames and learner states).
    pub fn recording_tap<T: Message>(&self) -> Result<Tap<T>, IpcError> {
        Ok(Tap {
            subscriber: self.subscriber_with_buffer::<T>(RECORDING_BUFFER)?,
            latest: None,
        })
    }
}
