//! Runtime CPU dispatch: one kernel source, compiled for AVX-512, for AVX2 + FMA and for the
//! portable scalar path, the best chosen when a controller step or a closed-loop run starts.
//!
//! A kernel is generic over [`Arith`], the one thing the paths differ in: [`Plain`] rounds
//! `a * b + c` twice (the scalar path, and the only path without the `simd` feature or off
//! x86_64), `Fused` rounds once (`f64::mul_add`, a hardware FMA). [`dispatch`] runs a
//! [`Kernel`] inside pulp's `WithSimd::with_simd` for the detected instruction set, so the
//! whole step or loop body, `#[inline(always)]` down to the leaf products, is compiled with
//! that set's target features. `Fused` carries pulp's token for that set: its lane
//! operations ([`Arith::mul_add_lanes`], [`Arith::mul_lanes`], [`Arith::add_lanes`]) are that
//! set's SIMD instructions on whole registers. `Fused` is only made here, inside that call; a
//! `mul_add` outside target features would be a slow software routine. Dispatch happens once
//! per step or run, never per filter.
//!
//! Paths agree to rounding (about 1e-15 relative per operation, tested to 1e-12 on whole
//! steps and runs); within one path results are bitwise deterministic.

use core::sync::atomic::{AtomicU8, Ordering};

/// The instruction set the kernels run with.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum KernelPath {
    /// x86-64-v4: AVX-512 F/BW/CD/DQ/VL with FMA.
    Avx512,
    /// x86-64-v3: AVX2 with FMA.
    Avx2,
    /// Portable scalar code, no FMA (the only path without the `simd` feature).
    Scalar,
}

impl KernelPath {
    /// `"avx512"`, `"avx2"` or `"scalar"`.
    pub fn name(self) -> &'static str {
        match self {
            Self::Avx512 => "avx512",
            Self::Avx2 => "avx2",
            Self::Scalar => "scalar",
        }
    }

    fn code(self) -> u8 {
        match self {
            Self::Avx512 => 3,
            Self::Avx2 => 2,
            Self::Scalar => 1,
        }
    }
}

/// 0: not detected yet; else [`KernelPath::code`] of the best the CPU has.
static DETECTED: AtomicU8 = AtomicU8::new(0);
/// 0: automatic; else the code of the path forced by [`force`].
static FORCED: AtomicU8 = AtomicU8::new(0);

/// The best path this build and CPU support (cpuid once, then cached).
pub fn detected() -> KernelPath {
    match DETECTED.load(Ordering::Relaxed) {
        3 => KernelPath::Avx512,
        2 => KernelPath::Avx2,
        1 => KernelPath::Scalar,
        _ => {
            let p = detect();
            DETECTED.store(p.code(), Ordering::Relaxed);
            p
        }
    }
}

#[cfg(all(feature = "simd", target_arch = "x86_64"))]
fn detect() -> KernelPath {
    if pulp::x86::V4::try_new().is_some() {
        KernelPath::Avx512
    } else if pulp::x86::V3::try_new().is_some() {
        KernelPath::Avx2
    } else {
        KernelPath::Scalar
    }
}

#[cfg(not(all(feature = "simd", target_arch = "x86_64")))]
fn detect() -> KernelPath {
    KernelPath::Scalar
}

/// The path [`dispatch`] takes now: the forced one if it is available, else the detected one.
pub fn active() -> KernelPath {
    let best = detected();
    match FORCED.load(Ordering::Relaxed) {
        1 => KernelPath::Scalar,
        2 if best != KernelPath::Scalar => KernelPath::Avx2,
        _ => best,
    }
}

/// Force a path for every later dispatch in this process (`None`: back to automatic), for
/// tests and benchmarks. Forcing a path the CPU lacks gives the best it has below it
/// ([`active`] says which runs). A step or run already under way finishes on its path.
pub fn force(path: Option<KernelPath>) {
    FORCED.store(path.map_or(0, KernelPath::code), Ordering::Relaxed);
}

/// [`force`] by name, as the bindings take it: `"auto"` (the best the CPU has), `"scalar"`,
/// `"avx2"` or `"avx512"`; any other name is refused and changes nothing.
pub fn force_named(name: &str) -> Result<(), UnknownPath<'_>> {
    force(match name {
        "auto" => None,
        "scalar" => Some(KernelPath::Scalar),
        "avx2" => Some(KernelPath::Avx2),
        "avx512" => Some(KernelPath::Avx512),
        _ => return Err(UnknownPath(name)),
    });
    Ok(())
}

/// A kernel path's name that [`force_named`] does not know.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct UnknownPath<'a>(pub &'a str);

impl core::fmt::Display for UnknownPath<'_> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(
            f,
            "path must be \"auto\", \"scalar\", \"avx2\" or \"avx512\", got {:?}",
            self.0
        )
    }
}

/// How a kernel multiplies and adds: `a * b + c`, rounded twice ([`Plain`]) or once
/// ([`Fused`]).
pub trait Arith: Copy + core::fmt::Debug + private::Sealed {
    /// `a * b + c`.
    fn mul_add(self, a: f64, b: f64, c: f64) -> f64;

    /// `sum_i a[i] b[i]` of two slices of one length, in a fixed order per path: four
    /// partial sums over chunks of four, then the tail ([`dot4`]), on [`Plain`], on
    /// four-lane registers and for fewer than two registers' worth; with eight-lane
    /// registers (AVX-512) [`Fused`] keeps two whole registers of partial sums and takes the
    /// tail as one masked register. Four lanes there are half a register, which LLVM split
    /// into SSE2 pairs with shuffles: a 200-entry dot product took the larger part of a
    /// 200-tap step that way.
    #[inline(always)]
    fn dot(self, a: &[f64], b: &[f64]) -> f64 {
        dot4(self, a, b)
    }

    /// `[a[l] * b[l] + c[l]]` for `N` lanes. [`Plain`] writes it lane by lane (LLVM packs it
    /// into SSE2 pairs); [`Fused`] as whole SIMD registers where `N` is a multiple of the
    /// register's width (8 lanes: one AVX-512 register, two AVX2 ones).
    #[inline(always)]
    fn mul_add_lanes<const N: usize>(self, a: [f64; N], b: [f64; N], c: [f64; N]) -> [f64; N] {
        let mut y = c;
        for l in 0..N {
            y[l] = self.mul_add(a[l], b[l], c[l]);
        }
        y
    }

    /// `[a[l] * b[l]]` for `N` lanes, as [`Arith::mul_add_lanes`].
    #[inline(always)]
    fn mul_lanes<const N: usize>(self, a: [f64; N], b: [f64; N]) -> [f64; N] {
        core::array::from_fn(|l| a[l] * b[l])
    }

    /// `[a[l] + b[l]]` for `N` lanes, as [`Arith::mul_add_lanes`].
    #[inline(always)]
    fn add_lanes<const N: usize>(self, a: [f64; N], b: [f64; N]) -> [f64; N] {
        core::array::from_fn(|l| a[l] + b[l])
    }
}

mod private {
    pub trait Sealed {}
    impl Sealed for super::Plain {}
    #[cfg(all(feature = "simd", target_arch = "x86_64"))]
    impl<S: pulp::Simd> Sealed for super::Fused<S> {}
}

/// [`Arith::dot`]'s order with four partial sums: one 4-lane multiply-add per chunk of four,
/// then the tail, then `(s0 + s1) + (s2 + s3) + tail`.
#[inline(always)]
pub fn dot4<A: Arith>(m: A, a: &[f64], b: &[f64]) -> f64 {
    debug_assert_eq!(a.len(), b.len());
    let mut acc = [0.0; 4];
    let (a4, b4) = (a.chunks_exact(4), b.chunks_exact(4));
    let (ra, rb) = (a4.remainder(), b4.remainder());
    for (a, b) in a4.zip(b4) {
        acc = m.mul_add_lanes([a[0], a[1], a[2], a[3]], [b[0], b[1], b[2], b[3]], acc);
    }
    let mut tail = 0.0;
    for (a, b) in ra.iter().zip(rb) {
        tail = m.mul_add(*a, *b, tail);
    }
    (acc[0] + acc[1]) + (acc[2] + acc[3]) + tail
}

/// The scalar path: separate multiply and add, as without the `simd` feature.
#[derive(Debug, Clone, Copy, Default)]
pub struct Plain;

impl Arith for Plain {
    #[inline(always)]
    fn mul_add(self, a: f64, b: f64, c: f64) -> f64 {
        a * b + c
    }
}

/// The dispatched paths: one rounding per multiply-add, with the instruction set `S` that
/// [`dispatch`] found. Only [`dispatch`] makes one, inside `S`'s target features.
///
/// Its lane operations are SIMD instructions of `S` (pulp's), not lane-by-lane code left for
/// LLVM to pack: LLVM's loop vectorizer took loops over `[f64; 8]` values (a weight row, a
/// matrix column) as loops of eight scalars and vectorized them across iterations, two at a
/// time with shuffles, before the whole-value packing could run. A loop over SIMD values is
/// left as written.
#[cfg(all(feature = "simd", target_arch = "x86_64"))]
#[derive(Debug, Clone, Copy)]
pub struct Fused<S>(S);

#[cfg(all(feature = "simd", target_arch = "x86_64"))]
impl<S: pulp::Simd> Arith for Fused<S> {
    #[inline(always)]
    fn mul_add(self, a: f64, b: f64, c: f64) -> f64 {
        a.mul_add(b, c)
    }

    #[inline(always)]
    fn dot(self, a: &[f64], b: &[f64]) -> f64 {
        let n = a.len().min(b.len());
        // Short ones (a few sensors, a 12-entry regressor row) would cost more in the
        // register's final sum than they gain.
        if S::F64_LANES < 8 || n < 2 * S::F64_LANES {
            return dot4(self, a, b);
        }
        let s = self.0;
        let m = n - n % S::F64_LANES;
        let av: &[S::f64s] = pulp::bytemuck::cast_slice(&a[..m]);
        let bv: &[S::f64s] = pulp::bytemuck::cast_slice(&b[..m]);
        let ((a2, ar), (b2, br)) = (av.as_chunks::<2>(), bv.as_chunks::<2>());
        let mut acc = [s.splat_f64s(0.0); 2];
        for (x, y) in a2.iter().zip(b2) {
            acc[0] = s.mul_add_f64s(x[0], y[0], acc[0]);
            acc[1] = s.mul_add_f64s(x[1], y[1], acc[1]);
        }
        for (x, y) in ar.iter().zip(br) {
            acc[0] = s.mul_add_f64s(*x, *y, acc[0]);
        }
        // The tail as one masked register (its other lanes are zeros, which add nothing).
        if m < n {
            let (x, y) = (s.partial_load_f64s(&a[m..n]), s.partial_load_f64s(&b[m..n]));
            acc[1] = s.mul_add_f64s(x, y, acc[1]);
        }
        s.reduce_sum_f64s(s.add_f64s(acc[0], acc[1]))
    }

    #[inline(always)]
    fn mul_add_lanes<const N: usize>(self, a: [f64; N], b: [f64; N], c: [f64; N]) -> [f64; N] {
        let s = self.0;
        registers::<S, 3, N>(
            [a, b, c],
            |[a, b, c]| s.mul_add_f64s(a, b, c),
            |[a, b, c]| a.mul_add(b, c),
        )
    }

    #[inline(always)]
    fn mul_lanes<const N: usize>(self, a: [f64; N], b: [f64; N]) -> [f64; N] {
        let s = self.0;
        registers::<S, 2, N>([a, b], |[a, b]| s.mul_f64s(a, b), |[a, b]| a * b)
    }

    #[inline(always)]
    fn add_lanes<const N: usize>(self, a: [f64; N], b: [f64; N]) -> [f64; N] {
        let s = self.0;
        registers::<S, 2, N>([a, b], |[a, b]| s.add_f64s(a, b), |[a, b]| a + b)
    }
}

/// `[f(args[..][l])]` for `N` lanes: `simd` on each register's worth of lanes where `N` is a
/// multiple of `S`'s width, else `scalar` lane by lane.
#[cfg(all(feature = "simd", target_arch = "x86_64"))]
#[inline(always)]
fn registers<S: pulp::Simd, const K: usize, const N: usize>(
    args: [[f64; N]; K],
    simd: impl Fn([S::f64s; K]) -> S::f64s,
    scalar: impl Fn([f64; K]) -> f64,
) -> [f64; N] {
    let mut y = [0.0; N];
    if N >= S::F64_LANES && N.is_multiple_of(S::F64_LANES) {
        let ys: &mut [S::f64s] = pulp::bytemuck::cast_slice_mut(&mut y[..]);
        for (r, y) in ys.iter_mut().enumerate() {
            *y = simd(core::array::from_fn(|k| {
                pulp::bytemuck::cast_slice::<f64, S::f64s>(&args[k][..])[r]
            }));
        }
    } else {
        for (l, y) in y.iter_mut().enumerate() {
            *y = scalar(core::array::from_fn(|k| args[k][l]));
        }
    }
    y
}

/// A computation to run on the dispatched path: `run` is `#[inline(always)]` and generic over
/// [`Arith`], so that its body is compiled inside the target-feature context.
pub trait Kernel {
    /// What it returns.
    type Output;
    /// The body, with `a` the path's arithmetic.
    fn run<A: Arith>(self, a: A) -> Self::Output;
}

/// Run `k` on the [`active`] path.
#[inline(always)]
pub fn dispatch<K: Kernel>(k: K) -> K::Output {
    run_on(active(), k)
}

/// Run `k` on `path` (or on the scalar path when this build or CPU lacks it).
#[inline(always)]
pub fn run_on<K: Kernel>(path: KernelPath, k: K) -> K::Output {
    #[cfg(all(feature = "simd", target_arch = "x86_64"))]
    {
        match path {
            KernelPath::Avx512 => {
                if let Some(s) = pulp::x86::V4::try_new() {
                    return pulp::Simd::vectorize(s, Vectorized(k));
                }
            }
            KernelPath::Avx2 => {
                if let Some(s) = pulp::x86::V3::try_new() {
                    return pulp::Simd::vectorize(s, Vectorized(k));
                }
            }
            KernelPath::Scalar => {}
        }
    }
    let _ = path;
    scalar(k)
}

/// The scalar path in a function of its own, as pulp's `vectorize` gives each SIMD path: the
/// kernel body is inlined here rather than into every caller of [`dispatch`] (a body that
/// large would leave the iterator adapters inside it outlined).
#[inline(never)]
fn scalar<K: Kernel>(k: K) -> K::Output {
    k.run(Plain)
}

#[cfg(all(feature = "simd", target_arch = "x86_64"))]
struct Vectorized<K>(K);

#[cfg(all(feature = "simd", target_arch = "x86_64"))]
impl<K: Kernel> pulp::WithSimd for Vectorized<K> {
    type Output = K::Output;

    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, simd: S) -> K::Output {
        self.0.run(Fused(simd))
    }
}

/// Chains of the FMA peak measurement: two FMA units with a latency of four cycles need eight
/// independent registers in flight; more hides the loop overhead.
#[cfg(feature = "simd")]
const PEAK_CHAINS: usize = 12;

/// The machine's multiply-add peak on the [`active`] path, in multiply-adds per ns:
/// [`PEAK_CHAINS`] independent FMA chains over full SIMD registers (8 lanes on AVX-512, 4 on
/// AVX2; the scalar path runs the same chains as separate multiply and add on SSE2 pairs),
/// the best of `repeats` timings of `iterations` steps each; both must be at least 1.
#[cfg(feature = "simd")]
pub fn fma_peak(iterations: usize, repeats: usize) -> Result<f64, crate::ConfigError> {
    for (what, n) in [("iterations", iterations), ("repeats", repeats)] {
        if n == 0 {
            return Err(crate::ConfigError::Empty { what });
        }
    }
    struct Peak(usize);
    impl pulp::WithSimd for Peak {
        type Output = (f64, usize);
        #[inline(always)]
        fn with_simd<S: pulp::Simd>(self, simd: S) -> (f64, usize) {
            let lanes = core::mem::size_of::<S::f64s>() / 8;
            let (b, c) = (
                simd.splat_f64s(core::hint::black_box(0.999_999)),
                simd.splat_f64s(core::hint::black_box(1e-9)),
            );
            let mut acc = [simd.splat_f64s(1.0); PEAK_CHAINS];
            // pulp's scalar `mul_add` is a software FMA: the scalar path multiplies and adds.
            let fused = lanes > 1;
            for _ in 0..self.0 {
                for a in &mut acc {
                    *a = if fused {
                        simd.mul_add_f64s(*a, b, c)
                    } else {
                        simd.add_f64s(simd.mul_f64s(*a, b), c)
                    };
                }
            }
            // No black_box inside the loop: it would store and reload the chains every step
            // (a memory round trip, not the FMA units, would be measured). The chains cannot be
            // folded without reassociation, and the sum below is kept.
            let s = acc.iter().fold(0.0, |s, a| s + simd.reduce_sum_f64s(*a));
            (s, lanes)
        }
    }
    let mut best = f64::INFINITY;
    let mut lanes = 1;
    for _ in 0..repeats {
        let t = std::time::Instant::now();
        let (s, l) = match active() {
            #[cfg(target_arch = "x86_64")]
            KernelPath::Avx512 => pulp::x86::V4::try_new()
                .map(|v| pulp::Simd::vectorize(v, Peak(iterations)))
                .unwrap_or_else(|| pulp::Simd::vectorize(pulp::Scalar, Peak(iterations))),
            #[cfg(target_arch = "x86_64")]
            KernelPath::Avx2 => pulp::x86::V3::try_new()
                .map(|v| pulp::Simd::vectorize(v, Peak(iterations)))
                .unwrap_or_else(|| pulp::Simd::vectorize(pulp::Scalar, Peak(iterations))),
            _ => pulp::Simd::vectorize(pulp::Scalar, Peak(iterations)),
        };
        let ns = t.elapsed().as_secs_f64() * 1e9;
        core::hint::black_box(s);
        lanes = l;
        best = best.min(ns);
    }
    Ok((iterations * PEAK_CHAINS * lanes) as f64 / best)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plain_and_fused_differ_only_in_rounding() {
        // 1 + 2^-30 squared minus its rounded square: zero unfused, 2^-60 fused.
        let x = 1.0 + f64::powi(2.0, -30);
        let p = x * x;
        assert_eq!(Plain.mul_add(x, x, -p), 0.0);
        #[cfg(all(feature = "simd", target_arch = "x86_64"))]
        if let Some(v) = pulp::x86::V3::try_new() {
            assert_eq!(Fused(v).mul_add(x, x, -p), f64::powi(2.0, -60));
        }
    }

    /// The lane operations of each arithmetic against their scalar forms, lane by lane, for
    /// widths below, at and above a register (and not a multiple of it).
    #[test]
    fn lane_products_are_the_scalar_ones() {
        fn check<A: Arith, const N: usize>(a: A) {
            let x = 1.0 + f64::powi(2.0, -30);
            let u: [f64; N] = core::array::from_fn(|l| x + l as f64);
            let v: [f64; N] = core::array::from_fn(|l| x - 0.5 * l as f64);
            let w: [f64; N] = core::array::from_fn(|l| -(u[l] * v[l]) + l as f64 * 1e-3);
            let (y, p, s) = (
                a.mul_add_lanes(u, v, w),
                a.mul_lanes(u, v),
                a.add_lanes(u, w),
            );
            for l in 0..N {
                let fma = a.mul_add(u[l], v[l], w[l]);
                assert_eq!(y[l].to_bits(), fma.to_bits(), "lane {l} of {N}");
                assert_eq!(
                    p[l].to_bits(),
                    (u[l] * v[l]).to_bits(),
                    "product, lane {l} of {N}"
                );
                assert_eq!(
                    s[l].to_bits(),
                    (u[l] + w[l]).to_bits(),
                    "sum, lane {l} of {N}"
                );
            }
        }
        fn all<A: Arith>(a: A) {
            check::<A, 1>(a);
            check::<A, 2>(a);
            check::<A, 4>(a);
            check::<A, 6>(a);
            check::<A, 8>(a);
            check::<A, 12>(a);
            check::<A, 16>(a);
        }
        all(Plain);
        #[cfg(all(feature = "simd", target_arch = "x86_64"))]
        {
            if let Some(v) = pulp::x86::V3::try_new() {
                all(Fused(v));
            }
            if let Some(v) = pulp::x86::V4::try_new() {
                all(Fused(v));
            }
        }
    }

    #[test]
    fn names_and_forcing() {
        assert_eq!(KernelPath::Avx512.name(), "avx512");
        let best = detected();
        if cfg!(all(feature = "simd", target_arch = "x86_64")) {
            // This project's machines have at least AVX2.
            assert_ne!(best, KernelPath::Scalar);
        } else {
            assert_eq!(best, KernelPath::Scalar);
        }
        // Which arithmetic a dispatched kernel gets.
        struct Which;
        impl Kernel for Which {
            type Output = f64;
            #[inline(always)]
            fn run<A: Arith>(self, a: A) -> f64 {
                let x = 1.0 + f64::powi(2.0, -30);
                a.mul_add(x, x, -(x * x))
            }
        }
        assert_eq!(run_on(KernelPath::Scalar, Which), 0.0);
        let fused = run_on(best, Which) != 0.0;
        assert_eq!(fused, best != KernelPath::Scalar);
    }
}
