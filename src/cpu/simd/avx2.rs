//! Four f64 lanes of AVX2: the [`Lanes`] operations, and the search's entry compiled for the
//! instruction set.

use std::arch::x86_64::*;

use super::core::{search_lanes, Lanes, Scratch};
use crate::cycle::StepInput;
use crate::ecms::{State, StepConsts, VariantConsts};
use crate::maps::UniformAxis;
use crate::model::Powertrain;
use crate::params::Params;

/// Four lanes of AVX2.
pub(super) struct Avx2;

impl Lanes for Avx2 {
    type V = __m256d;
    type M = __m256d;
    type I = __m128i;
    const N: usize = 4;
    const ALL: u32 = 0b1111;
    super::one_to_one! {
        splat(x: f64) -> __m256d = _mm256_set1_pd;
        zero() -> __m256d = _mm256_setzero_pd;
        add(a: __m256d, b: __m256d) -> __m256d = _mm256_add_pd;
        sub(a: __m256d, b: __m256d) -> __m256d = _mm256_sub_pd;
        mul(a: __m256d, b: __m256d) -> __m256d = _mm256_mul_pd;
        div(a: __m256d, b: __m256d) -> __m256d = _mm256_div_pd;
        sqrt(a: __m256d) -> __m256d = _mm256_sqrt_pd;
        max(a: __m256d, b: __m256d) -> __m256d = _mm256_max_pd;
        min(a: __m256d, b: __m256d) -> __m256d = _mm256_min_pd;
        ge(a: __m256d, b: __m256d) -> __m256d = _mm256_cmp_pd::<_CMP_GE_OQ>;
        gt(a: __m256d, b: __m256d) -> __m256d = _mm256_cmp_pd::<_CMP_GT_OQ>;
        le(a: __m256d, b: __m256d) -> __m256d = _mm256_cmp_pd::<_CMP_LE_OQ>;
        lt(a: __m256d, b: __m256d) -> __m256d = _mm256_cmp_pd::<_CMP_LT_OQ>;
        nlt(a: __m256d, b: __m256d) -> __m256d = _mm256_cmp_pd::<_CMP_NLT_UQ>;
        and(a: __m256d, b: __m256d) -> __m256d = _mm256_and_pd;
        or(a: __m256d, b: __m256d) -> __m256d = _mm256_or_pd;
        andnot(a: __m256d, b: __m256d) -> __m256d = _mm256_andnot_pd;
        trunc(a: __m256d) -> __m128i = _mm256_cvttpd_epi32;
        to_f64(i: __m128i) -> __m256d = _mm256_cvtepi32_pd;
        load(from: *const f64) -> __m256d = _mm256_loadu_pd;
        store(to: *mut f64, a: __m256d) -> () = _mm256_storeu_pd;
    }
    #[inline(always)]
    unsafe fn indices(j0: usize) -> __m256d {
        let j = j0 as f64;
        _mm256_setr_pd(j, j + 1.0, j + 2.0, j + 3.0)
    }
    #[inline(always)]
    unsafe fn abs(a: __m256d) -> __m256d {
        _mm256_andnot_pd(_mm256_set1_pd(-0.0), a)
    }
    #[inline(always)]
    unsafe fn neg(a: __m256d) -> __m256d {
        _mm256_xor_pd(a, _mm256_set1_pd(-0.0))
    }
    #[inline(always)]
    unsafe fn all_set() -> __m256d {
        let z = _mm256_setzero_pd();
        _mm256_cmp_pd::<_CMP_EQ_OQ>(z, z)
    }
    #[inline(always)]
    unsafe fn bits(m: __m256d) -> u32 {
        _mm256_movemask_pd(m) as u32
    }
    #[inline(always)]
    unsafe fn select(m: __m256d, t: __m256d, f: __m256d) -> __m256d {
        _mm256_blendv_pd(f, t, m)
    }
    #[inline(always)]
    unsafe fn add_one_where(m: __m256d, a: __m256d) -> __m256d {
        _mm256_add_pd(a, _mm256_and_pd(m, _mm256_set1_pd(1.0)))
    }
    #[inline(always)]
    unsafe fn gather(base: *const f64, i: __m128i) -> __m256d {
        // SAFETY: the caller's contract.
        unsafe { _mm256_i32gather_pd::<8>(base, i) }
    }
}

/// The search of one step in these lanes (`core::search_lanes` compiled with AVX2).
///
/// # Safety
/// The CPU has AVX2.
#[allow(clippy::too_many_arguments)]
#[target_feature(enable = "avx2")]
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
    // SAFETY: AVX2 is present (this function's contract).
    unsafe { search_lanes::<Avx2>(scratch, pt, p, vc, sc, inp, st, eta_x, fuel_x) }
}
