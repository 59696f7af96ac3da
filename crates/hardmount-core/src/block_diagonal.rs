//! State space with `A` block diagonal in 1x1 and 2x2 blocks (a real modal form), or
//! block triangular with consecutive blocks coupled one way (a chain, for repeated poles).
//!
//! `x[k+1] = A x[k] + B u[k]`, `y[k] = C x[k] + D u[k]`, the output computed from the old
//! state. `A` costs three multiply-adds per state (a tridiagonal sweep) instead of `n`.
//! `[C D]` and `B` are repacked in panels of eight rows, column after column, so the products
//! stream through memory once with the eight row sums held in registers (SIMD lanes): a
//! dot product's strict float order cannot be vectorized, and a column axpy reloads and
//! stores the output for every column.

use alloc::vec::Vec;

use crate::{
    simd::{Arith, Plain},
    state_space::{check_abcd, dimensions},
    FilterError, StateSpaceState,
};

/// Coefficients of a block-diagonal state-space system; shapes as [`crate::StateSpace`].
#[derive(Debug, Clone, PartialEq)]
pub struct BlockDiagonal {
    n_states: usize,
    n_inputs: usize,
    n_outputs: usize,
    /// `A[i, i]`.
    diag: Vec<f64>,
    /// `A[i, i + 1]` (`n - 1` values): inside a 2x2 block, or a one-way coupling of two
    /// consecutive blocks of a chain.
    upper: Vec<f64>,
    /// `A[i + 1, i]`, likewise.
    lower: Vec<f64>,
    /// First state of every 2x2 block.
    pairs: Vec<usize>,
    /// The inputs `B` reads: its columns outside this range are zero and skipped (the
    /// error filter's mixing is driven by `v''` alone, 6 of its 18 inputs).
    b_inputs: core::ops::Range<usize>,
    /// `B[:, b_inputs]` (n x b_inputs.len()) in panels.
    b: Panels,
    /// `[C D]` (q x (n + p)) in panels.
    cd: Panels,
    /// `D` column-major, for [`Self::d_column`].
    d_cols: Vec<f64>,
}

/// Rows per panel: one AVX-512 register, two AVX2 ones.
const PANEL: usize = 8;

/// A row-major `rows x cols` matrix in panels of [`PANEL`] rows (the last one padded with
/// zeros): panel `b` holds column `j` of rows `4b..4b+4` at `[(b * cols + j) * 4..][..4]`.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Panels {
    cols: usize,
    data: Vec<f64>,
}

impl Panels {
    pub(crate) fn new(rows: usize, cols: usize, m: &[f64]) -> Self {
        let mut data = alloc::vec![0.0; rows.div_ceil(PANEL) * PANEL * cols];
        for r in 0..rows {
            for j in 0..cols {
                data[((r / PANEL) * cols + j) * PANEL + r % PANEL] = m[r * cols + j];
            }
        }
        Self { cols, data }
    }

    /// From a column-major `rows x cols` matrix.
    pub(crate) fn from_columns(rows: usize, cols: usize, m_cols: &[f64]) -> Self {
        let row_major: Vec<f64> = (0..rows * cols)
            .map(|k| m_cols[(k % cols) * rows + k / cols])
            .collect();
        Self::new(rows, cols, &row_major)
    }

    /// `y += M x` (`y.len()` rows, `x.len()` columns): as [`Self::mul`], the sums then added.
    #[inline(always)]
    pub(crate) fn add_mul<A: Arith>(&self, a: A, x: &[f64], y: &mut [f64]) {
        debug_assert!(x.len() <= self.cols);
        let cols = self.cols;
        if cols == 0 {
            return;
        }
        for (panel, y) in self
            .data
            .chunks_exact(PANEL * cols)
            .zip(y.chunks_mut(PANEL))
        {
            let mut acc = [[0.0; PANEL]; 2];
            accumulate(a, panel, x, &mut acc);
            for ((y, a0), a1) in y.iter_mut().zip(acc[0]).zip(acc[1]) {
                *y += a0 + a1;
            }
        }
    }

    /// `y = M[:, ..x.len() + u.len()] [x; u]`: the leading columns times `x`, the next ones
    /// times `u`, any further columns taken as zero.
    #[inline(always)]
    fn mul<A: Arith>(&self, a: A, x: &[f64], u: &[f64], y: &mut [f64]) {
        let cols = self.cols;
        if cols == 0 {
            y.fill(0.0);
            return;
        }
        debug_assert!(x.len() + u.len() <= cols);
        for (panel, y) in self
            .data
            .chunks_exact(PANEL * cols)
            .zip(y.chunks_mut(PANEL))
        {
            let mut acc = [[0.0; PANEL]; 2];
            let (px, pu) = panel.split_at((PANEL * x.len()).min(panel.len()));
            accumulate(a, px, x, &mut acc);
            accumulate(a, pu, u, &mut acc);
            for ((y, a0), a1) in y.iter_mut().zip(acc[0]).zip(acc[1]) {
                *y = a0 + a1;
            }
        }
    }
}

/// `s += A x` for the tridiagonal `A` (`diag`, `upper[i] = A[i, i + 1]`, `lower[i] = A[i + 1,
/// i]`), in one pass: per row the diagonal, then the upper, then the lower coupling (the
/// order of three separate sweeps, so the same numbers), the inner rows [`TRI`] at a time as
/// whole-register multiply-adds. Three sweeps had three loops' set-up and alias checks.
#[inline(always)]
fn tridiagonal<A: Arith>(
    a: A,
    diag: &[f64],
    upper: &[f64],
    lower: &[f64],
    x: &[f64],
    s: &mut [f64],
) {
    let n = x.len();
    let couplings = n.saturating_sub(1);
    debug_assert!(diag.len() == n && s.len() == n);
    debug_assert!(upper.len() == couplings && lower.len() == couplings);
    match n {
        0 => return,
        1 => {
            s[0] = a.mul_add(diag[0], x[0], s[0]);
            return;
        }
        _ => {}
    }
    s[0] = a.mul_add(upper[0], x[1], a.mul_add(diag[0], x[0], s[0]));
    // Rows 1..n-1 have all three terms: `TRI` at a time, from whole chunks (no index checks).
    let inner = n - 2;
    let (sc, _) = s[1..n - 1].as_chunks_mut::<TRI>();
    let (dc, _) = diag[1..n - 1].as_chunks::<TRI>();
    let (uc, _) = upper[1..].as_chunks::<TRI>();
    let (lc, _) = lower[..inner].as_chunks::<TRI>();
    let (xp, _) = x[..inner].as_chunks::<TRI>();
    let (xc, _) = x[1..n - 1].as_chunks::<TRI>();
    let (xn, _) = x[2..].as_chunks::<TRI>();
    let rows = sc.iter_mut().zip(dc.iter().zip(uc).zip(lc));
    for ((s, ((d, u), l)), ((xp, xc), xn)) in rows.zip(xp.iter().zip(xc).zip(xn)) {
        let r = a.mul_add_lanes(*d, *xc, *s);
        let r = a.mul_add_lanes(*u, *xn, r);
        *s = a.mul_add_lanes(*l, *xp, r);
    }
    for i in 1 + inner / TRI * TRI..n - 1 {
        let v = a.mul_add(diag[i], x[i], s[i]);
        let v = a.mul_add(upper[i], x[i + 1], v);
        s[i] = a.mul_add(lower[i - 1], x[i - 1], v);
    }
    let l = n - 1;
    s[l] = a.mul_add(lower[l - 1], x[l - 1], a.mul_add(diag[l], x[l], s[l]));
}

/// Rows per step of [`tridiagonal`]: one AVX2 register.
const TRI: usize = 4;

/// `acc += panel[:, ..x.len()] x`, two columns at a time into two sets of sums so that
/// consecutive additions do not wait on each other.
/// On a dispatched path each column is one whole-register multiply-add of `PANEL` lanes.
#[inline(always)]
fn accumulate<A: Arith>(a: A, panel: &[f64], x: &[f64], acc: &mut [[f64; PANEL]; 2]) {
    let mut pairs = panel.chunks_exact(2 * PANEL).zip(x.chunks_exact(2));
    for (c, x) in &mut pairs {
        acc[0] = a.mul_add_lanes(col(&c[..PANEL]), [x[0]; PANEL], acc[0]);
        acc[1] = a.mul_add_lanes(col(&c[PANEL..]), [x[1]; PANEL], acc[1]);
    }
    if x.len() % 2 == 1 {
        let j = x.len() - 1;
        if let Some(c) = panel.get(PANEL * j..PANEL * (j + 1)) {
            acc[0] = a.mul_add_lanes(col(c), [x[j]; PANEL], acc[0]);
        }
    }
}

/// One panel column.
#[inline(always)]
fn col(c: &[f64]) -> [f64; PANEL] {
    let mut v = [0.0; PANEL];
    v.copy_from_slice(&c[..PANEL]);
    v
}

/// Column-major copy of a row-major `rows x cols` matrix.
fn columns(rows: usize, cols: usize, m: &[f64]) -> Vec<f64> {
    (0..rows * cols)
        .map(|i| m[(i % rows) * cols + i / rows])
        .collect()
}

/// The smallest range of columns outside which a row-major `rows x cols` matrix is zero
/// (empty when all of it is).
fn nonzero_columns(rows: usize, cols: usize, m: &[f64]) -> core::ops::Range<usize> {
    let used = |j: usize| (0..rows).any(|r| m[r * cols + j] != 0.0);
    match (0..cols).find(|&j| used(j)) {
        None => 0..0,
        Some(first) => first..(first..cols).rfind(|&j| used(j)).map_or(first, |j| j + 1),
    }
}

/// `[C D]` row-major from row-major `C` (q x n) and `D` (q x p).
fn cd_rows(n: usize, p: usize, q: usize, c: &[f64], d: &[f64]) -> Vec<f64> {
    (0..q)
        .flat_map(|r| c[r * n..(r + 1) * n].iter().chain(&d[r * p..(r + 1) * p]))
        .copied()
        .collect()
}

impl BlockDiagonal {
    /// Validate and copy row-major coefficients (shapes of [`crate::StateSpace::new`]).
    ///
    /// `A` must be tridiagonal, in 1x1 and 2x2 diagonal blocks found from its zero pattern:
    /// states `i, i + 1` form a 2x2 block when `A[i, i+1]` and `A[i+1, i]` are both nonzero.
    /// A coupling with one of the two zero is one way and joins consecutive blocks into a
    /// chain (a Jordan chain of a repeated pole, a cascade of sections): `A` is then block
    /// triangular, its eigenvalues those of its diagonal blocks, since a tridiagonal
    /// matrix's characteristic polynomial depends on its couplings only through the
    /// products `A[i, i+1] A[i+1, i]`. Two consecutive two-way couplings are a coupled group
    /// of three states and are refused. Every block must be stable: `|a| < 1`, or for 2x2
    /// `|det| < 1` and `|trace| < 1 + det`. The sweep computes `A x` from the old `x` only,
    /// so a chain needs no order of its own.
    pub fn new(
        n_states: usize,
        n_inputs: usize,
        n_outputs: usize,
        a: &[f64],
        b: &[f64],
        c: &[f64],
        d: &[f64],
    ) -> Result<Self, FilterError> {
        let (n, p, q) = (n_states, n_inputs, n_outputs);
        check_abcd((n, p, q), a, b, c, d)?;
        let at = |i: usize, j: usize| a[i * n + j];
        if let Some(k) = (0..n * n).find(|&k| (k / n).abs_diff(k % n) > 1 && a[k] != 0.0) {
            return Err(FilterError::NotBlockDiagonal {
                row: k / n,
                col: k % n,
            });
        }
        let two_way = |i: usize| i + 1 < n && at(i, i + 1) != 0.0 && at(i + 1, i) != 0.0;
        let mut pairs = Vec::new();
        let mut i = 0;
        while i < n {
            if two_way(i) {
                if two_way(i + 1) {
                    // States i, i+1, i+2 coupled both ways: a 3x3 (or larger) block.
                    return Err(FilterError::NotBlockDiagonal {
                        row: i + 1,
                        col: i + 2,
                    });
                }
                let (trace, det) = (
                    at(i, i) + at(i + 1, i + 1),
                    at(i, i) * at(i + 1, i + 1) - at(i, i + 1) * at(i + 1, i),
                );
                if !(det.abs() < 1.0 && trace.abs() < 1.0 + det) {
                    return Err(FilterError::UnstableBlock {
                        state: i,
                        size: 2,
                        trace,
                        det,
                    });
                }
                pairs.push(i);
                i += 2;
            } else {
                if at(i, i).abs() >= 1.0 {
                    return Err(FilterError::UnstableBlock {
                        state: i,
                        size: 1,
                        trace: at(i, i),
                        det: 0.0,
                    });
                }
                i += 1;
            }
        }
        let diag: Vec<f64> = (0..n).map(|i| at(i, i)).collect();
        let upper: Vec<f64> = (1..n).map(|i| at(i - 1, i)).collect();
        let lower: Vec<f64> = (1..n).map(|i| at(i, i - 1)).collect();
        let b_inputs = nonzero_columns(n, p, b);
        let b_used: Vec<f64> = (0..n)
            .flat_map(|r| b[r * p..(r + 1) * p][b_inputs.clone()].iter().copied())
            .collect();
        Ok(Self {
            n_states: n,
            n_inputs: p,
            n_outputs: q,
            diag,
            upper,
            lower,
            pairs,
            b: Panels::new(n, b_inputs.len(), &b_used),
            b_inputs,
            cd: Panels::new(q, n + p, &cd_rows(n, p, q, c, d)),
            d_cols: columns(q, p, d),
        })
    }

    dimensions!();

    /// First state of every 2x2 block; every other state is a 1x1 block.
    pub fn pairs(&self) -> &[usize] {
        &self.pairs
    }

    /// Column `l` of `D` (`n_outputs` values), e.g. to split the feedthrough of one input
    /// group from another.
    pub fn d_column(&self, l: usize) -> &[f64] {
        let q = self.n_outputs;
        &self.d_cols[l * q..(l + 1) * q]
    }

    /// One sample: writes `y[k]` from `x[k]` and `u[k]`, then advances `x` to `x[k+1]`.
    #[inline]
    pub fn process(&self, state: &mut StateSpaceState, u: &[f64], y: &mut [f64]) {
        self.process_with(Plain, state, u, y);
    }

    /// [`Self::process`] with the arithmetic of a dispatched path ([`crate::simd`]).
    #[inline(always)]
    pub fn process_with<A: Arith>(
        &self,
        a: A,
        state: &mut StateSpaceState,
        u: &[f64],
        y: &mut [f64],
    ) {
        debug_assert_eq!(u.len(), self.n_inputs);
        self.free_output_with(a, state, u, y);
        self.update_with(a, state, u);
    }

    /// `y = C x + D u` from the current state, which is not changed.
    #[inline]
    pub fn output(&self, state: &StateSpaceState, u: &[f64], y: &mut [f64]) {
        debug_assert_eq!(u.len(), self.n_inputs);
        self.free_output(state, u, y);
    }

    /// `y = C x + D[:, ..m] u_head` with `m = u_head.len()`: the output for the leading
    /// inputs given and the trailing ones zero, state unchanged. The closed loop uses it for
    /// the part of the plant output that does not depend on the actuator input.
    #[inline]
    pub fn free_output(&self, state: &StateSpaceState, u_head: &[f64], y: &mut [f64]) {
        self.free_output_with(Plain, state, u_head, y);
    }

    /// [`Self::free_output`] with the arithmetic of a dispatched path.
    #[inline(always)]
    pub fn free_output_with<A: Arith>(
        &self,
        a: A,
        state: &StateSpaceState,
        u_head: &[f64],
        y: &mut [f64],
    ) {
        debug_assert_eq!(y.len(), self.n_outputs);
        debug_assert!(u_head.len() <= self.n_inputs);
        debug_assert_eq!(state.x.len(), self.n_states);
        self.cd.mul(a, &state.x, u_head, y);
    }

    /// `x <- A x + B u`.
    #[inline]
    pub fn update(&self, state: &mut StateSpaceState, u: &[f64]) {
        self.update_with(Plain, state, u);
    }

    /// [`Self::update`] with the arithmetic of a dispatched path.
    #[inline(always)]
    pub fn update_with<A: Arith>(&self, a: A, state: &mut StateSpaceState, u: &[f64]) {
        debug_assert_eq!(u.len(), self.n_inputs);
        debug_assert_eq!(state.x.len(), self.n_states);
        let StateSpaceState { x, scratch } = state;
        if x.is_empty() {
            return;
        }
        self.b.mul(a, &u[self.b_inputs.clone()], &[], scratch);
        tridiagonal(a, &self.diag, &self.upper, &self.lower, x, scratch);
        core::mem::swap(x, scratch);
    }

    /// Multiply-adds per [`Self::process`] of the structure: `q (n + p)` for the output,
    /// `n p'` for `B u` (`p'` the inputs between `B`'s first and last nonzero column) and
    /// `3 n - 2` for the tridiagonal `A x`. (The panels pad `q` and `n` to multiples of 8
    /// rows; the padding rows run in otherwise idle SIMD lanes.)
    pub fn macs_per_sample(&self) -> usize {
        let (n, p, q) = (self.n_states, self.n_inputs, self.n_outputs);
        q * (n + p) + n * self.b_inputs.len() + (3 * n).saturating_sub(2)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{test_noise, StateSpace};
    use alloc::vec;

    /// The one-pass tridiagonal product against the three sweeps it replaced (diagonal,
    /// upper, lower), bitwise, on the scalar and the dispatched path, for sizes around the
    /// register width.
    #[test]
    fn tridiagonal_is_the_three_sweeps() {
        struct Both(usize);
        impl crate::simd::Kernel for Both {
            type Output = (Vec<f64>, Vec<f64>);
            #[inline(always)]
            fn run<A: Arith>(self, a: A) -> (Vec<f64>, Vec<f64>) {
                let n = self.0;
                let v = test_noise(70 + n as u64, 5 * n + 2);
                let (d, x, s0) = (&v[..n], &v[n..2 * n], &v[2 * n..3 * n]);
                let up = &v[3 * n..4 * n + 1][..n.saturating_sub(1)];
                let lo = &v[4 * n + 1..5 * n + 2][..n.saturating_sub(1)];
                let mut one = s0.to_vec();
                tridiagonal(a, d, up, lo, x, &mut one);
                let mut three = s0.to_vec();
                for ((s, &d), &x) in three.iter_mut().zip(d).zip(x) {
                    *s = a.mul_add(d, x, *s);
                }
                for ((s, &d), &x) in three.iter_mut().zip(up).zip(x.iter().skip(1)) {
                    *s = a.mul_add(d, x, *s);
                }
                for ((s, &d), &x) in three.iter_mut().skip(1).zip(lo).zip(x) {
                    *s = a.mul_add(d, x, *s);
                }
                (one, three)
            }
        }
        for n in 0..=14 {
            for path in [crate::simd::KernelPath::Scalar, crate::simd::detected()] {
                let (one, three) = crate::simd::run_on(path, Both(n));
                let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                assert_eq!(bits(&one), bits(&three), "n = {n}, {path:?}");
            }
        }
    }

    /// Rotation-like 2x2 block with radius `r` and angle `t`, plus one 1x1 block, in the
    /// order [1x1, 2x2, 2x2, 1x1]: 6 states.
    fn modal_a() -> Vec<f64> {
        let n = 6;
        let mut a = vec![0.0; n * n];
        a[0] = 0.5;
        for (i, (r, t)) in [(1usize, (0.95f64, 0.3f64)), (3, (0.8, 1.2))] {
            let (c, s) = (r * t.cos(), r * t.sin());
            a[i * n + i] = c;
            a[i * n + i + 1] = -s * 0.5;
            a[(i + 1) * n + i] = s * 2.0;
            a[(i + 1) * n + i + 1] = c;
        }
        a[35] = -0.9;
        a
    }

    #[test]
    fn matches_dense_state_space() {
        let (n, p, q) = (6, 3, 2);
        let a = modal_a();
        let (b, c, d) = (
            test_noise(1, n * p),
            test_noise(2, q * n),
            test_noise(3, q * p),
        );
        let bd = BlockDiagonal::new(n, p, q, &a, &b, &c, &d).unwrap();
        assert_eq!(bd.pairs(), &[1, 3]);
        let ss = StateSpace::new(n, p, q, &a, &b, &c, &d).unwrap();
        let (mut s1, mut s2) = (bd.new_state(), ss.new_state());
        let (mut y1, mut y2) = ([0.0; 2], [0.0; 2]);
        let u = test_noise(4, 3 * 3000);
        for u in u.chunks_exact(3) {
            bd.process(&mut s1, u, &mut y1);
            ss.process(&mut s2, u, &mut y2);
            for (y1, y2) in y1.iter().zip(&y2) {
                assert!((y1 - y2).abs() < 1e-13, "{y1} vs {y2}");
            }
        }
        for (x1, x2) in s1.x().iter().zip(s2.x()) {
            assert!((x1 - x2).abs() < 1e-13);
        }
    }

    /// A chain of 13 states: a triple pole as a Jordan chain (couplings below the diagonal),
    /// fed into a 2x2 block, which is fed by the next 2x2 block through `A[4, 5]` (above),
    /// then a 1x1 block and a 2x2 block each fed by the block before, and a triple pole
    /// chained above the diagonal: every kind of one-way coupling, across the sweep's
    /// chunks of [`TRI`] rows.
    fn chain_a() -> (usize, Vec<f64>) {
        let n = 13;
        let mut a = vec![0.0; n * n];
        let mut set = |i: usize, j: usize, v: f64| a[i * n + j] = v;
        for i in 0..3 {
            set(i, i, 0.9);
        }
        set(1, 0, 1.0);
        set(2, 1, 0.7);
        for (i, (r, t)) in [
            (3usize, (0.97f64, 0.2f64)),
            (5, (0.9, 0.9)),
            (8, (0.6, 2.0)),
        ] {
            let (c, s) = (r * t.cos(), r * t.sin());
            set(i, i, c);
            set(i, i + 1, -s * 0.5);
            set(i + 1, i, s * 2.0);
            set(i + 1, i + 1, c);
        }
        set(3, 2, 0.4);
        set(4, 5, -1.3);
        set(7, 7, -0.5);
        set(7, 6, 0.8);
        set(8, 7, 2.0);
        for i in 10..13 {
            set(i, i, -0.8);
        }
        set(10, 11, 0.6);
        set(11, 12, -1.1);
        (n, a)
    }

    /// The chain stepped by the kernel, on the scalar and the dispatched path, against a
    /// plain dense `x' = A x + B u`, `y = C x + D u` loop.
    #[test]
    fn chain_matches_dense_loop() {
        #[derive(Clone)]
        struct Run<'a>(&'a BlockDiagonal, &'a [f64]);
        impl crate::simd::Kernel for Run<'_> {
            type Output = (Vec<f64>, Vec<f64>);
            #[inline(always)]
            fn run<A: Arith>(self, a: A) -> (Vec<f64>, Vec<f64>) {
                let (bd, u) = (self.0, self.1);
                let mut s = bd.new_state();
                let mut y = vec![0.0; bd.n_outputs() * (u.len() / bd.n_inputs())];
                for (u, y) in u
                    .chunks_exact(bd.n_inputs())
                    .zip(y.chunks_exact_mut(bd.n_outputs()))
                {
                    bd.process_with(a, &mut s, u, y);
                }
                (y, s.x().to_vec())
            }
        }
        let (n, a) = chain_a();
        let (p, q) = (3, 2);
        let (b, c, d) = (
            test_noise(31, n * p),
            test_noise(32, q * n),
            test_noise(33, q * p),
        );
        let bd = BlockDiagonal::new(n, p, q, &a, &b, &c, &d).unwrap();
        assert_eq!(bd.pairs(), &[3, 5, 8]);
        let steps = 3000;
        let u = test_noise(34, p * steps);
        let (mut x, mut y_ref) = (vec![0.0; n], Vec::with_capacity(q * steps));
        for u in u.chunks_exact(p) {
            for r in 0..q {
                let cx: f64 = (0..n).map(|j| c[r * n + j] * x[j]).sum();
                let du: f64 = (0..p).map(|j| d[r * p + j] * u[j]).sum();
                y_ref.push(cx + du);
            }
            x = (0..n)
                .map(|i| {
                    let ax: f64 = (0..n).map(|j| a[i * n + j] * x[j]).sum();
                    ax + (0..p).map(|j| b[i * p + j] * u[j]).sum::<f64>()
                })
                .collect();
        }
        let rel = |got: &[f64], want: &[f64]| {
            let scale = want.iter().fold(0.0f64, |m, v| m.max(v.abs()));
            let err = got
                .iter()
                .zip(want)
                .fold(0.0f64, |m, (g, w)| m.max((g - w).abs()));
            assert!(
                scale > 1.0,
                "the chain's states must grow past the input's scale"
            );
            err / scale
        };
        for path in [crate::simd::KernelPath::Scalar, crate::simd::detected()] {
            let (y, xk) = crate::simd::run_on(path, Run(&bd, &u));
            assert!(
                rel(&y, &y_ref) < 1e-12,
                "y, {path:?}: {:e}",
                rel(&y, &y_ref)
            );
            assert!(rel(&xk, &x) < 1e-12, "x, {path:?}: {:e}", rel(&xk, &x));
        }
    }

    /// `B`'s zero columns outside its first and last nonzero one are skipped, with the
    /// same results as the dense product and the multiply-adds counted for the used ones.
    #[test]
    fn zero_input_columns_are_skipped() {
        let (n, p, q) = (6, 5, 2);
        let mut b = test_noise(1, n * p);
        for r in 0..n {
            // columns 0 and 4 zero, column 2 zero but inside the used range
            for j in [0, 2, 4] {
                b[r * p + j] = 0.0;
            }
        }
        let (c, d) = (test_noise(2, q * n), test_noise(3, q * p));
        let a = modal_a();
        let bd = BlockDiagonal::new(n, p, q, &a, &b, &c, &d).unwrap();
        assert_eq!(bd.b_inputs, 1..4);
        assert_eq!(bd.macs_per_sample(), q * (n + p) + n * 3 + 3 * n - 2);
        let ss = StateSpace::new(n, p, q, &a, &b, &c, &d).unwrap();
        let (mut s1, mut s2) = (bd.new_state(), ss.new_state());
        let (mut y1, mut y2) = ([0.0; 2], [0.0; 2]);
        for u in test_noise(4, p * 2000).chunks_exact(p) {
            bd.process(&mut s1, u, &mut y1);
            ss.process(&mut s2, u, &mut y2);
            for (y1, y2) in y1.iter().zip(&y2) {
                assert!((y1 - y2).abs() < 1e-13, "{y1} vs {y2}");
            }
        }
        let none = BlockDiagonal::new(n, p, q, &a, &[0.0; 30], &c, &d).unwrap();
        assert_eq!(none.b_inputs, 0..0);
        let mut s = none.new_state();
        none.process(&mut s, &[1.0; 5], &mut y1);
        none.process(&mut s, &[1.0; 5], &mut y1);
        assert!(s.x().iter().all(|&x| x == 0.0));
    }

    #[test]
    fn free_output_is_output_with_trailing_inputs_zero() {
        let (n, p, q) = (6, 3, 2);
        let (b, c, d) = (
            test_noise(1, n * p),
            test_noise(2, q * n),
            test_noise(3, q * p),
        );
        let bd = BlockDiagonal::new(n, p, q, &modal_a(), &b, &c, &d).unwrap();
        let mut s = bd.new_state();
        s.x_mut().copy_from_slice(&test_noise(5, n));
        let (mut y1, mut y2) = ([0.0; 2], [0.0; 2]);
        bd.free_output(&s, &[0.3], &mut y1);
        bd.output(&s, &[0.3, 0.0, 0.0], &mut y2);
        assert_eq!(y1, y2);
        assert_eq!(bd.d_column(2), &[d[2], d[5]]);
    }

    #[test]
    fn zero_states_is_a_gain() {
        let bd = BlockDiagonal::new(0, 2, 1, &[], &[], &[], &[2.0, -1.0]).unwrap();
        let mut s = bd.new_state();
        let mut y = [0.0];
        bd.process(&mut s, &[3.0, 1.0], &mut y);
        assert_eq!(y, [5.0]);
        assert_eq!(bd.macs_per_sample(), 2);
    }

    #[test]
    fn refuses_dense_and_unstable() {
        let d3 = |a: &[f64]| BlockDiagonal::new(3, 1, 1, a, &[0.0; 3], &[0.0; 3], &[0.0]);
        // Far off-diagonal entry.
        let e = d3(&[0.5, 0.0, 0.1, 0.0, 0.5, 0.0, 0.0, 0.0, 0.5]).unwrap_err();
        assert_eq!(e, FilterError::NotBlockDiagonal { row: 0, col: 2 });
        // Chain 0-1-2 coupled both ways at 0-1 and at 1-2: a 3x3 block.
        let e = d3(&[0.5, 0.1, 0.0, 0.3, 0.5, 0.4, 0.0, 0.2, 0.5]).unwrap_err();
        assert_eq!(e, FilterError::NotBlockDiagonal { row: 1, col: 2 });
        assert!(e.to_string().contains("one way only"), "{e}");
        // The same couplings one way each (a[0, 1] and a[2, 1]): triangular, accepted.
        assert!(d3(&[0.5, 0.1, 0.0, 0.0, 0.5, 0.0, 0.0, 0.2, 0.5]).is_ok());
        // A dense random matrix.
        let e = d3(&test_noise(8, 9)).unwrap_err();
        assert_eq!(e, FilterError::NotBlockDiagonal { row: 0, col: 2 });
        // Unstable 1x1.
        let e = d3(&[0.5, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.5]).unwrap_err();
        assert!(matches!(
            e,
            FilterError::UnstableBlock {
                state: 1,
                size: 1,
                ..
            }
        ));
        // 2x2 with complex poles of radius 1.1 (det 1.21).
        let (c, s) = (1.1 * 0.3f64.cos(), 1.1 * 0.3f64.sin());
        let e = d3(&[0.5, 0.0, 0.0, 0.0, c, -s, 0.0, s, c]).unwrap_err();
        assert!(matches!(
            e,
            FilterError::UnstableBlock {
                state: 1,
                size: 2,
                ..
            }
        ));
        assert!(e.to_string().contains("|det| < 1"), "{e}");
        // 2x2 with real poles 0.44 and -1.14 (trace -0.7, det -0.5: |trace| < 1 + det fails).
        let e = d3(&[0.5, 0.0, 0.0, 0.0, 0.5, 1.0, 0.0, -0.1, -1.2]).unwrap_err();
        assert!(matches!(
            e,
            FilterError::UnstableBlock {
                state: 1,
                size: 2,
                ..
            }
        ));
        // Upper triangular, poles 0.5 and -1.2 on the diagonal: the 1x1 block at 2.
        let e = d3(&[0.5, 0.0, 0.0, 0.0, 0.5, 1.0, 0.0, 0.0, -1.2]).unwrap_err();
        assert!(matches!(
            e,
            FilterError::UnstableBlock {
                state: 2,
                size: 1,
                ..
            }
        ));
        // A Jordan chain's repeated pole just inside the circle, where 1 - trace + det of
        // its triangular 2x2 (1e-20) is lost to rounding: judged entry by entry, accepted.
        let r = 1.0 - 1e-10;
        assert!(d3(&[r, 0.0, 0.0, 1.0, r, 0.0, 0.0, 1.0, r]).is_ok());
        // Stable real 2x2 (upper triangular: poles 0.5, -0.9) is accepted.
        assert!(d3(&[0.5, 0.0, 0.0, 0.0, 0.5, 1.0, 0.0, 0.0, -0.9]).is_ok());
        assert!(matches!(
            BlockDiagonal::new(2, 1, 1, &[0.0; 4], &[0.0; 3], &[0.0; 2], &[0.0]),
            Err(FilterError::DimensionMismatch { what: "b", .. })
        ));
        assert!(matches!(
            BlockDiagonal::new(1, 1, 1, &[f64::NAN], &[0.0], &[0.0], &[0.0]),
            Err(FilterError::NonFinite {
                what: "a",
                index: 0
            })
        ));
    }
}
