//! Where the library's warnings go (a cycle with odd time steps, a design key an axis overrides,
//! a study resumed on another backend): to the sink the program installs, else nowhere. The
//! library prints nothing itself; the CLI installs a sink that prints `warning: ...` on stderr,
//! the Python package one that collects them for Python's `warnings`.

use std::sync::{Arc, RwLock};

/// A receiver of warning lines (without the `warning: ` prefix).
pub type Sink = Arc<dyn Fn(&str) + Send + Sync>;

static SINK: RwLock<Option<Sink>> = RwLock::new(None);

/// Sends every later warning to `sink` (None: drops them).
pub fn set_sink(sink: Option<Sink>) {
    *SINK.write().unwrap_or_else(|e| e.into_inner()) = sink;
}

/// Hands a warning to the installed sink, if any.
pub fn emit(line: &str) {
    let sink = SINK.read().unwrap_or_else(|e| e.into_inner()).clone();
    if let Some(s) = sink {
        s(line);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::Mutex;

    #[test]
    fn warnings_reach_the_sink_and_none_drops_them() {
        let heard = Arc::new(Mutex::new(Vec::new()));
        let h = heard.clone();
        set_sink(Some(Arc::new(move |w: &str| {
            h.lock().unwrap().push(w.to_string())
        })));
        emit("one");
        set_sink(None);
        emit("two");
        assert_eq!(*heard.lock().unwrap(), vec!["one".to_string()]);
    }
}
