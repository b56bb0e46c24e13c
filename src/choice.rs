//! Options named by a word: on the command line (`--backend gpu`), in a design
//! (`controller.kind = "dp"`) and from Python (`backend="gpu"`). Each option type lists its words
//! once ([`Choice::CHOICES`]); the CLI builds its parsers and help from the list, so the library
//! needs no argument parser.

/// An option named by one of a fixed set of words.
pub trait Choice: Copy + PartialEq + Send + Sync + 'static {
    /// What the option is (for messages).
    const WHAT: &'static str;
    /// Every value with its word and a one-line meaning, in the order help lists them.
    const CHOICES: &'static [(Self, &'static str, &'static str)];

    /// The value a word names (case-insensitive), or a message listing the words.
    fn parse(word: &str) -> Result<Self, String> {
        Self::CHOICES
            .iter()
            .find(|(_, w, _)| w.eq_ignore_ascii_case(word))
            .map(|(v, _, _)| *v)
            .ok_or_else(|| {
                format!(
                    "{} {word:?}: expected one of {}",
                    Self::WHAT,
                    Self::words().join(", ")
                )
            })
    }

    /// This value's word.
    fn word(self) -> &'static str {
        Self::CHOICES
            .iter()
            .find(|(v, _, _)| *v == self)
            .map(|(_, w, _)| *w)
            .expect("every value is listed")
    }

    /// The words, in order.
    fn words() -> Vec<&'static str> {
        Self::CHOICES.iter().map(|(_, w, _)| *w).collect()
    }
}

impl Choice for crate::Backend {
    const WHAT: &'static str = "backend";
    const CHOICES: &'static [(Self, &'static str, &'static str)] = &[
        (
            crate::Backend::Auto,
            "auto",
            "A hardware GPU when there is one, else the CPU path",
        ),
        (crate::Backend::Cpu, "cpu", "The f64 CPU reference path"),
        (
            crate::Backend::Gpu,
            "gpu",
            "The WGSL kernels on any adapter, software ones included",
        ),
    ];
}

impl Choice for crate::config::Controller {
    const WHAT: &'static str = "controller";
    const CHOICES: &'static [(Self, &'static str, &'static str)] = &[
        (
            crate::config::Controller::Ecms,
            "ecms",
            "The adaptive, aging-aware ECMS (the default)",
        ),
        (
            crate::config::Controller::Dp,
            "dp",
            "Dynamic programming over the SoC: the optimal benchmark (either path)",
        ),
        (
            crate::config::Controller::Both,
            "both",
            "A study's ECMS rows with the DP of the same variants beside them (fuel_dp_g, dp_gap_pct)",
        ),
    ];
}

impl Choice for crate::config::Kind {
    const WHAT: &'static str = "procedure";
    const CHOICES: &'static [(Self, &'static str, &'static str)] = &[
        (
            crate::config::Kind::Single,
            "single",
            "One cycle from `battery.soc_initial` (the single-cycle run)",
        ),
        (
            crate::config::Kind::Wltp,
            "wltp",
            "The WLTP charge-depleting and charge-sustaining tests",
        ),
    ];
}

impl Choice for crate::columns::Format {
    const WHAT: &'static str = "format";
    const CHOICES: &'static [(Self, &'static str, &'static str)] = &[
        (
            crate::columns::Format::Csv,
            "csv",
            "results.csv (and pareto.csv)",
        ),
        (
            crate::columns::Format::Parquet,
            "parquet",
            "results.parquet (and pareto.parquet)",
        ),
        (crate::columns::Format::Both, "both", "Both"),
    ];
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Controller;

    #[test]
    fn words_round_trip_and_unknown_words_list_the_choices() {
        for &(v, w, _) in Controller::CHOICES {
            assert_eq!(Controller::parse(w), Ok(v));
            assert_eq!(Controller::parse(&w.to_uppercase()), Ok(v));
            assert_eq!(v.word(), w);
        }
        assert_eq!(
            crate::Backend::parse("tpu"),
            Err("backend \"tpu\": expected one of auto, cpu, gpu".to_string())
        );
    }
}
