//! Inputs whose newest message was refused (a NaN joint state, an image of the wrong
//! size, a path on another grid): while any is, no command goes out.

use std::collections::BTreeMap;

#[derive(Debug, Default)]
pub(super) struct BadInputs {
    /// Each refused input and why.
    current: BTreeMap<&'static str, String>,
}

impl BadInputs {
    /// `what`'s newest message was good: it no longer holds the commands back.
    pub fn good(&mut self, what: &'static str) {
        if self.current.remove(what).is_some() {
            tracing::info!("{what}: good again");
        }
    }

    /// `what`'s newest message was refused: logged once per reason, not per message.
    pub fn refuse(&mut self, what: &'static str, reason: String) {
        if self.current.get(what) != Some(&reason) {
            tracing::error!("{what} refused: {reason}");
        }
        self.current.insert(what, reason);
    }

    /// The first refused input and why, if any.
    pub fn first(&self) -> Option<(&'static str, &str)> {
        self.current.iter().next().map(|(w, r)| (*w, r.as_str()))
    }
}
