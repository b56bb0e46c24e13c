//! Eight f64 lanes of AVX-512 (F and DQ), with mask registers: the [`Lanes`] operations, and
//! the search's entry compiled for the instruction set.

use std::arch::x86_64::*;

use super::core::{search_lanes, Lanes, Scratch};
use crate::cycle::StepInput;
use crate::ecms::{State, StepConsts, VariantConsts};
use crate::maps::UniformAxis;
use crate::model::Powertrain;
use crate::params::Params;

/// Eight lanes of AVX-512 (F and DQ), with mask registers.
pub(super) struct Avx512;

impl Lanes for Avx512 {
    type V = __m512d;
    type M = __mmask8;
    type I = __m256i;
    const N: usize = 8;
    const ALL: u32 = 0xff;
    super::one_to_one! {
        splat(x: f64) -> __m512d = _mm512_set1_pd;
        zero() -> __m512d = _mm512_setzero_pd;
        add(a: __m512d, b: __m512d) -> __m512d = _mm512_add_pd;
        sub(a: __m512d, b: __m512d) -> __m512d = _mm512_sub_pd;
        mul(a: __m512d, b: __m512d) -> __m512d = _mm512_mul_pd;
        div(a: __m512d, b: __m512d) -> __m512d = _mm512_div_pd;
        sqrt(a: __m512d) -> __m512d = _mm512_sqrt_pd;
        max(a: __m512d, b: __m512d) -> __m512d = _mm512_max_pd;
        min(a: __m512d, b: __m512d) -> __m512d = _mm512_min_pd;
        ge(a: __m512d, b: __m512d) -> __mmask8 = _mm512_cmp_pd_mask::<_CMP_GE_OQ>;
        gt(a: __m512d, b: __m512d) -> __mmask8 = _mm512_cmp_pd_mask::<_CMP_GT_OQ>;
        le(a: __m512d, b: __m512d) -> __mmask8 = _mm512_cmp_pd_mask::<_CMP_LE_OQ>;
        lt(a: __m512d, b: __m512d) -> __mmask8 = _mm512_cmp_pd_mask::<_CMP_LT_OQ>;
        nlt(a: __m512d, b: __m512d) -> __mmask8 = _mm512_cmp_pd_mask::<_CMP_NLT_UQ>;
        trunc(a: __m512d) -> __m256i = _mm512_cvttpd_epi32;
        to_f64(i: __m256i) -> __m512d = _mm512_cvtepi32_pd;
        load(from: *const f64) -> __m512d = _mm512_loadu_pd;
        store(to: *mut f64, a: __m512d) -> () = _mm512_storeu_pd;
    }
    #[inline(always)]
    unsafe fn indices(j0: usize) -> __m512d {
        _mm512_add_pd(
            _mm512_set1_pd(j0 as f64),
            _mm512_setr_pd(0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0),
        )
    }
    #[inline(always)]
    unsafe fn abs(a: __m512d) -> __m512d {
        _mm512_andnot_pd(_mm512_set1_pd(-0.0), a)
    }
    #[inline(always)]
    unsafe fn neg(a: __m512d) -> __m512d {
        _mm512_xor_pd(a, _mm512_set1_pd(-0.0))
    }
    #[inline(always)]
    unsafe fn and(a: __mmask8, b: __mmask8) -> __mmask8 {
        a & b
    }
    #[inline(always)]
    unsafe fn or(a: __mmask8, b: __mmask8) -> __mmask8 {
        a | b
    }
    #[inline(always)]
    unsafe fn andnot(a: __mmask8, b: __mmask8) -> __mmask8 {
        !a & b
    }
    #[inline(always)]
    unsafe fn all_set() -> __mmask8 {
        0xff
    }
    #[inline(always)]
    unsafe fn bits(m: __mmask8) -> u32 {
        m as u32
    }
    #[inline(always)]
    unsafe fn select(m: __mmask8, t: __m512d, f: __m512d) -> __m512d {
        _mm512_mask_blend_pd(m, f, t)
    }
    #[inline(always)]
    unsafe fn add_one_where(m: __mmask8, a: __m512d) -> __m512d {
        _mm512_mask_add_pd(a, m, a, _mm512_set1_pd(1.0))
    }
    #[inline(always)]
    unsafe fn gather(base: *const f64, i: __m256i) -> __m512d {
        // SAFETY: the caller's contract.
        unsafe { _mm512_i32gather_pd::<8>(i, base) }
    }
}

/// The search of one step in these lanes (`core::search_lanes` compiled with AVX-512 F and DQ).
///
/// # Safety
/// The CPU has AVX-512 F and DQ.
#[allow(clippy::too_many_arguments)]
#[target_feature(enable = "avx512f,avx512dq")]
pub(super) unsafe fn search(
    scratch: &mut Scratch,
    pt: &Powertrain,
    p: &Params,
    vc: &VariantConsts,
    sc: &StepConsts,
    inp: &StepInput,
    st: &State,
    eta_x: UniformAxis,
    fuel_x: UniformAxis,
) -> Option<u32> {
    // SAFETY: AVX-512 F and DQ are present (this function's contract).
    unsafe { search_lanes::<Avx512>(scratch, pt, p, vc, sc, inp, st, eta_x, fuel_x) }
}
