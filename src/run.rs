//! What a controller's run over a cycle gives back, on either path: the end of the run
//! ([`RunEnd`]: the totals and the final state of the ECMS layer's step, `crate::ecms`) and the
//! record of each step's decision ([`Decision`]), in the one encoding the WGSL kernels write and
//! the f64 path reads.

use crate::ecms::{Accum, State};

pub use crate::records::UNMET_BIT;

/// The end of one variant's run over one cycle.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RunEnd {
    pub acc: Accum,
    pub state: State,
}

/// One step's decision: the chosen candidate and whether the step was unmet (the fallback
/// candidate that does not follow the trace).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Decision {
    /// The candidate's index in the step's candidate list (`ecms::step_consts`).
    pub index: u32,
    pub unmet: bool,
}

impl Decision {
    /// The record's u32: the index in the low 31 bits, bit 31 ([`UNMET_BIT`]) set on an
    /// unmet step, as the kernels write it.
    pub fn encode(self) -> u32 {
        self.index | if self.unmet { UNMET_BIT } else { 0 }
    }

    /// The decision of a record written by [`Decision::encode`] or a kernel.
    pub fn decode(d: u32) -> Decision {
        Decision {
            index: d & !UNMET_BIT,
            unmet: d & UNMET_BIT != 0,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_decision_round_trips_and_keeps_the_index_out_of_the_unmet_bit() {
        for (index, unmet, code) in [
            (0, false, 0),
            (0, true, 0x8000_0000),
            (37, false, 37),
            (37, true, 0x8000_0025),
            (0x7fff_ffff, true, 0xffff_ffff),
        ] {
            let d = Decision { index, unmet };
            assert_eq!(d.encode(), code);
            assert_eq!(Decision::decode(code), d);
        }
    }
}
