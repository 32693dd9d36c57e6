//! Block-banded normal matrices with a dense border ("arrow" matrices), and their
//! Cholesky factorisation by block elimination.
//!
//! A fit over `F` frames that share some parameters (a body's shape) has normal
//! equations of the form
//!
//! ```text
//!     ⎡ A₀₀  A₁₀ᵀ A₂₀ᵀ           B₀ᵀ ⎤      Aᵢᵢ   the parameters of block i (a frame's pose)
//!     ⎢ A₁₀  A₁₁  A₂₁ᵀ  ⋱         B₁ᵀ ⎥      Aᵢⱼ   couplings of blocks at most `bandwidth`
//! H = ⎢ A₂₀  A₂₁  A₂₂   ⋱         B₂ᵀ ⎥            apart (a smoothness prior over
//!     ⎢       ⋱    ⋱    ⋱         ⋮  ⎥            neighbouring frames)
//!     ⎣ B₀   B₁   B₂    …          C  ⎦      Bᵢ, C the shared border (the shape)
//! ```
//!
//! [`BlockArrow`] stores only these blocks. Its Cholesky factor `L` has the same
//! pattern (no fill outside the band and the border), so it is computed block by block:
//!
//! ```text
//! L_ij = (A_ij − Σ_{h<j} L_ih L_jhᵀ) L_jj⁻ᵀ          j ∈ [i − bandwidth, i)
//! L_ii = chol(A_ii − Σ_{h<i} L_ih L_ihᵀ)
//! L_Bi = (B_i − Σ_{h<i} L_Bh L_ihᵀ) L_ii⁻ᵀ             the border row
//! L_BB = chol(C − Σ_i L_Bi L_Biᵀ)                      the Schur complement onto the border
//! ```
//!
//! — block elimination with a Schur complement onto the border, the alternative to a
//! general sparse Cholesky that needs no symbolic analysis and no sparse crate: the
//! pattern is known exactly, and the dense block operations are nalgebra's. The cost is
//! `O(F · (bandwidth + 1) · p³)` for blocks of `p` parameters, linear in the frame count.

use nalgebra::{DMatrix, DVector};

use super::NormalMatrix;

/// Where a position of the parameter vector lives in a [`BlockArrow`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Slot {
    Block { block: usize, offset: usize },
    Border { offset: usize },
}

/// A symmetric matrix over `n` positions split into ordered blocks coupled up to
/// `bandwidth` blocks apart, plus a border coupled to everything (see the module
/// documentation). Entries outside that pattern are zero by construction.
#[derive(Debug, Clone)]
pub struct BlockArrow {
    blocks: Vec<Vec<usize>>,
    border: Vec<usize>,
    bandwidth: usize,
    slots: Vec<Slot>,
    /// `A_ii`.
    diagonal: Vec<DMatrix<f64>>,
    /// `lower[i][d − 1] = A_{i, i−d}` for `d = 1 ..= min(bandwidth, i)`.
    lower: Vec<Vec<DMatrix<f64>>>,
    /// `B_i`: border rows × block `i` columns.
    border_rows: Vec<DMatrix<f64>>,
    /// `C`.
    corner: DMatrix<f64>,
}

/// The structure given to [`BlockArrow::new`] does not partition the positions.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("block structure: {0}")]
pub struct StructureError(String);

impl BlockArrow {
    /// A zero matrix whose positions `0..n` are split into `blocks` (in block order) and
    /// the `border`; every position must appear exactly once.
    pub fn new(
        blocks: Vec<Vec<usize>>,
        border: Vec<usize>,
        bandwidth: usize,
    ) -> Result<BlockArrow, StructureError> {
        let n = blocks.iter().map(Vec::len).sum::<usize>() + border.len();
        let mut slots = vec![None; n];
        let mut place = |p: usize, slot: Slot| -> Result<(), StructureError> {
            match slots.get_mut(p) {
                Some(s @ None) => {
                    *s = Some(slot);
                    Ok(())
                }
                Some(Some(_)) => Err(StructureError(format!("position {p} appears twice"))),
                None => Err(StructureError(format!(
                    "position {p} is outside 0..{n} (the number of positions given)"
                ))),
            }
        };
        for (block, positions) in blocks.iter().enumerate() {
            for (offset, &p) in positions.iter().enumerate() {
                place(p, Slot::Block { block, offset })?;
            }
        }
        for (offset, &p) in border.iter().enumerate() {
            place(p, Slot::Border { offset })?;
        }
        let slots: Vec<Slot> = slots.into_iter().map(|s| s.expect("all placed")).collect();
        let s = border.len();
        let diagonal = blocks
            .iter()
            .map(|b| DMatrix::zeros(b.len(), b.len()))
            .collect();
        let lower = (0..blocks.len())
            .map(|i| {
                (1..=bandwidth.min(i))
                    .map(|d| DMatrix::zeros(blocks[i].len(), blocks[i - d].len()))
                    .collect()
            })
            .collect();
        let border_rows = blocks.iter().map(|b| DMatrix::zeros(s, b.len())).collect();
        Ok(BlockArrow {
            blocks,
            border,
            bandwidth,
            slots,
            diagonal,
            lower,
            border_rows,
            corner: DMatrix::zeros(s, s),
        })
    }

    /// Number of blocks.
    pub fn block_count(&self) -> usize {
        self.blocks.len()
    }

    /// How many blocks apart two blocks may be coupled.
    pub fn bandwidth(&self) -> usize {
        self.bandwidth
    }

    /// Adds `v` to the entries `(i, j)` and `(j, i)` (once when `i == j`).
    ///
    /// # Panics
    /// When `(i, j)` couples two blocks further apart than the bandwidth: the caller
    /// built the structure, so that is a programming error.
    pub fn add(&mut self, i: usize, j: usize, v: f64) {
        match (self.slots[i], self.slots[j]) {
            (Slot::Border { offset: a }, Slot::Border { offset: b }) => {
                self.corner[(a, b)] += v;
                if a != b {
                    self.corner[(b, a)] += v;
                }
            }
            (Slot::Border { offset: a }, Slot::Block { block, offset: b })
            | (Slot::Block { block, offset: b }, Slot::Border { offset: a }) => {
                self.border_rows[block][(a, b)] += v;
            }
            (
                Slot::Block {
                    block: bi,
                    offset: oi,
                },
                Slot::Block {
                    block: bj,
                    offset: oj,
                },
            ) => {
                if bi == bj {
                    self.diagonal[bi][(oi, oj)] += v;
                    if oi != oj {
                        self.diagonal[bi][(oj, oi)] += v;
                    }
                } else {
                    let (hi, ohi, lo, olo) = if bi > bj {
                        (bi, oi, bj, oj)
                    } else {
                        (bj, oj, bi, oi)
                    };
                    let d = hi - lo;
                    assert!(
                        d <= self.bandwidth,
                        "blocks {lo} and {hi} are coupled beyond the bandwidth {}",
                        self.bandwidth
                    );
                    self.lower[hi][d - 1][(ohi, olo)] += v;
                }
            }
        }
    }

    /// The entry `(i, j)`.
    pub fn get(&self, i: usize, j: usize) -> f64 {
        match (self.slots[i], self.slots[j]) {
            (Slot::Border { offset: a }, Slot::Border { offset: b }) => self.corner[(a, b)],
            (Slot::Border { offset: a }, Slot::Block { block, offset: b })
            | (Slot::Block { block, offset: b }, Slot::Border { offset: a }) => {
                self.border_rows[block][(a, b)]
            }
            (
                Slot::Block {
                    block: bi,
                    offset: oi,
                },
                Slot::Block {
                    block: bj,
                    offset: oj,
                },
            ) => {
                if bi == bj {
                    self.diagonal[bi][(oi, oj)]
                } else {
                    let (hi, ohi, lo, olo) = if bi > bj {
                        (bi, oi, bj, oj)
                    } else {
                        (bj, oj, bi, oi)
                    };
                    let d = hi - lo;
                    if d > self.bandwidth {
                        0.0
                    } else {
                        self.lower[hi][d - 1][(ohi, olo)]
                    }
                }
            }
        }
    }

    /// The same matrix, stored densely (for tests and covariance estimates).
    pub fn to_dense(&self) -> DMatrix<f64> {
        let n = self.slots.len();
        DMatrix::from_fn(n, n, |i, j| self.get(i, j))
    }

    fn gather(&self, x: &DVector<f64>, positions: &[usize]) -> DVector<f64> {
        DVector::from_iterator(positions.len(), positions.iter().map(|&p| x[p]))
    }

    fn scatter(out: &mut DVector<f64>, positions: &[usize], v: &DVector<f64>) {
        for (k, &p) in positions.iter().enumerate() {
            out[p] += v[k];
        }
    }

    /// The damped copy that [`NormalMatrix::solve_damped`] factorises: closed positions
    /// become identity rows and columns.
    fn damped(&self, open: &[bool], damping: &[f64]) -> BlockArrow {
        let mut m = self.clone();
        for (p, slot) in self.slots.iter().enumerate() {
            match *slot {
                Slot::Block { block, offset } => {
                    if open[p] {
                        m.diagonal[block][(offset, offset)] += damping[p];
                        continue;
                    }
                    m.diagonal[block].row_mut(offset).fill(0.0);
                    m.diagonal[block].column_mut(offset).fill(0.0);
                    m.diagonal[block][(offset, offset)] = 1.0;
                    for l in &mut m.lower[block] {
                        l.row_mut(offset).fill(0.0);
                    }
                    for later in block + 1..=(block + self.bandwidth).min(self.blocks.len() - 1) {
                        m.lower[later][later - block - 1]
                            .column_mut(offset)
                            .fill(0.0);
                    }
                    m.border_rows[block].column_mut(offset).fill(0.0);
                }
                Slot::Border { offset } => {
                    if open[p] {
                        m.corner[(offset, offset)] += damping[p];
                        continue;
                    }
                    m.corner.row_mut(offset).fill(0.0);
                    m.corner.column_mut(offset).fill(0.0);
                    m.corner[(offset, offset)] = 1.0;
                    for b in &mut m.border_rows {
                        b.row_mut(offset).fill(0.0);
                    }
                }
            }
        }
        m
    }

    /// Solves `H x = rhs` by the block Cholesky factorisation of the module
    /// documentation; `None` when `H` is not positive definite.
    pub fn solve(&self, rhs: &DVector<f64>) -> Option<DVector<f64>> {
        let nb = self.blocks.len();
        let bw = self.bandwidth;
        // Factor.
        let mut l_diag: Vec<DMatrix<f64>> = Vec::with_capacity(nb);
        let mut l_lower: Vec<Vec<DMatrix<f64>>> = Vec::with_capacity(nb);
        let mut l_border: Vec<DMatrix<f64>> = Vec::with_capacity(nb);
        for i in 0..nb {
            let reach = bw.min(i);
            // row[d − 1] = L_{i, i−d}, computed from the furthest block to the nearest,
            // since L_{i,j} needs L_{i,h} for every h < j.
            let mut row: Vec<DMatrix<f64>> = vec![DMatrix::zeros(0, 0); reach];
            for d in (1..=reach).rev() {
                let j = i - d;
                let mut a = self.lower[i][d - 1].clone();
                for h in (i - reach)..j {
                    a -= &row[i - h - 1] * l_lower[j][j - h - 1].transpose();
                }
                // a L_jj⁻ᵀ: solve L_jj Xᵀ = aᵀ.
                row[d - 1] = l_diag[j]
                    .solve_lower_triangular(&a.transpose())?
                    .transpose();
            }
            // `row` now holds L_{i, i−d} for d = 1 ..= min(bw, i), nearest first.
            let mut a = self.diagonal[i].clone();
            for l in &row {
                a -= l * l.transpose();
            }
            let chol = a.cholesky()?;
            let l_ii = chol.unpack();
            let mut b = self.border_rows[i].clone();
            for (d, l_ih) in row.iter().enumerate() {
                let h = i - d - 1;
                b -= &l_border[h] * l_ih.transpose();
            }
            let l_bi = if b.nrows() > 0 {
                l_ii.solve_lower_triangular(&b.transpose())?.transpose()
            } else {
                b
            };
            l_diag.push(l_ii);
            l_lower.push(row);
            l_border.push(l_bi);
        }
        let mut c = self.corner.clone();
        for l in &l_border {
            c -= l * l.transpose();
        }
        let l_bb = if c.nrows() > 0 {
            Some(c.cholesky()?.unpack())
        } else {
            None
        };
        // Forward: L y = rhs.
        let mut y: Vec<DVector<f64>> = Vec::with_capacity(nb);
        for i in 0..nb {
            let mut r = self.gather(rhs, &self.blocks[i]);
            for (d, l) in l_lower[i].iter().enumerate() {
                r -= l * &y[i - d - 1];
            }
            y.push(l_diag[i].solve_lower_triangular(&r)?);
        }
        let y_b = match &l_bb {
            Some(l_bb) => {
                let mut r = self.gather(rhs, &self.border);
                for (i, l) in l_border.iter().enumerate() {
                    r -= l * &y[i];
                }
                l_bb.solve_lower_triangular(&r)?
            }
            None => DVector::zeros(0),
        };
        // Backward: Lᵀ x = y.
        let x_b = match &l_bb {
            Some(l_bb) => l_bb.tr_solve_lower_triangular(&y_b)?,
            None => DVector::zeros(0),
        };
        let mut x: Vec<DVector<f64>> = vec![DVector::zeros(0); nb];
        for i in (0..nb).rev() {
            let mut r = y[i].clone();
            for g in i + 1..=(i + bw).min(nb.saturating_sub(1)) {
                r -= l_lower[g][g - i - 1].transpose() * &x[g];
            }
            if !x_b.is_empty() {
                r -= l_border[i].transpose() * &x_b;
            }
            x[i] = l_diag[i].tr_solve_lower_triangular(&r)?;
        }
        let mut out = DVector::zeros(self.slots.len());
        for (i, xi) in x.iter().enumerate() {
            Self::scatter(&mut out, &self.blocks[i], xi);
        }
        Self::scatter(&mut out, &self.border, &x_b);
        out.iter().all(|v| v.is_finite()).then_some(out)
    }
}

impl NormalMatrix for BlockArrow {
    fn dim(&self) -> usize {
        self.slots.len()
    }

    fn diagonal_entries(&self) -> Vec<f64> {
        (0..self.slots.len()).map(|p| self.get(p, p)).collect()
    }

    fn mul_vector(&self, x: &DVector<f64>) -> DVector<f64> {
        let mut out = DVector::zeros(self.slots.len());
        let xb = self.gather(x, &self.border);
        let mut border_out = &self.corner * &xb;
        for i in 0..self.blocks.len() {
            let xi = self.gather(x, &self.blocks[i]);
            let mut yi = &self.diagonal[i] * &xi + self.border_rows[i].transpose() * &xb;
            border_out += &self.border_rows[i] * &xi;
            for (d, l) in self.lower[i].iter().enumerate() {
                let j = i - d - 1;
                let xj = self.gather(x, &self.blocks[j]);
                yi += l * &xj;
                let back = l.transpose() * &xi;
                Self::scatter(&mut out, &self.blocks[j], &back);
            }
            Self::scatter(&mut out, &self.blocks[i], &yi);
        }
        Self::scatter(&mut out, &self.border, &border_out);
        out
    }

    fn solve_damped(
        &self,
        open: &[bool],
        damping: &[f64],
        rhs: &DVector<f64>,
    ) -> Option<DVector<f64>> {
        let mut rhs = rhs.clone();
        for (p, o) in open.iter().enumerate() {
            if !o {
                rhs[p] = 0.0;
            }
        }
        self.damped(open, damping).solve(&rhs)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng, rngs::StdRng};

    /// A random positive definite arrow matrix with blocks of varied sizes, positions
    /// shuffled, and its dense copy built independently.
    fn random_arrow(rng: &mut StdRng, sizes: &[usize], border: usize, bw: usize) -> BlockArrow {
        let n: usize = sizes.iter().sum::<usize>() + border;
        let mut positions: Vec<usize> = (0..n).collect();
        for i in (1..n).rev() {
            positions.swap(i, rng.random_range(0..=i));
        }
        let mut it = positions.into_iter();
        let blocks: Vec<Vec<usize>> = sizes.iter().map(|&s| (&mut it).take(s).collect()).collect();
        let border_pos: Vec<usize> = it.collect();
        let mut m = BlockArrow::new(blocks.clone(), border_pos.clone(), bw).unwrap();
        // JᵀJ of random rows, each touching one block, its neighbours within bw, and
        // the border: positive definite by construction (plus a small ridge).
        for _ in 0..(4 * n) {
            let mut touched: Vec<usize> = Vec::new();
            if !blocks.is_empty() {
                let b = rng.random_range(0..blocks.len());
                for block in &blocks[b..=(b + bw).min(blocks.len() - 1)] {
                    touched.extend(block);
                }
            }
            touched.extend(&border_pos);
            let vals: Vec<f64> = touched
                .iter()
                .map(|_| rng.random_range(-1.0..1.0))
                .collect();
            for (a, &i) in touched.iter().enumerate() {
                for (c, &j) in touched.iter().enumerate().skip(a) {
                    m.add(i, j, vals[a] * vals[c]);
                }
            }
        }
        for p in 0..n {
            m.add(p, p, 0.1);
        }
        m
    }

    #[test]
    fn block_solve_matches_the_dense_solve() {
        let mut rng = StdRng::seed_from_u64(3);
        for (sizes, border, bw) in [
            (vec![3, 4, 2, 5, 3], 4, 2),
            (vec![3, 4, 2, 5, 3, 1, 4], 0, 1),
            (vec![6], 3, 2),
            (vec![2, 2, 2, 2], 2, 0),
            (vec![], 5, 2),
        ] {
            let m = random_arrow(&mut rng, &sizes, border, bw);
            let n = m.dim();
            let dense = m.to_dense();
            assert!((&dense - dense.transpose()).amax() < 1e-12);
            let rhs = DVector::from_fn(n, |_, _| rng.random_range(-1.0..1.0));
            let x = m.solve(&rhs).expect("positive definite");
            let expected = dense.clone().cholesky().unwrap().solve(&rhs);
            assert!((&x - &expected).amax() < 1e-9, "{sizes:?} {border} {bw}");
            let y = m.mul_vector(&x);
            assert!((&y - &dense * &x).amax() < 1e-9);
            // Damped, with some positions closed: the open part solves the damped
            // open sub-system; closed positions come back zero.
            let open: Vec<bool> = (0..n).map(|_| rng.random_bool(0.7)).collect();
            let damping: Vec<f64> = (0..n).map(|_| rng.random_range(0.0..0.5)).collect();
            let x = m.solve_damped(&open, &damping, &rhs).unwrap();
            let idx: Vec<usize> = (0..n).filter(|&p| open[p]).collect();
            let sub = DMatrix::from_fn(idx.len(), idx.len(), |a, b| {
                dense[(idx[a], idx[b])] + if a == b { damping[idx[a]] } else { 0.0 }
            });
            let sub_rhs = DVector::from_fn(idx.len(), |a, _| rhs[idx[a]]);
            let expected = sub.cholesky().unwrap().solve(&sub_rhs);
            for (a, &p) in idx.iter().enumerate() {
                assert!((x[p] - expected[a]).abs() < 1e-9);
            }
            for p in (0..n).filter(|&p| !open[p]) {
                assert_eq!(x[p], 0.0);
            }
        }
    }

    #[test]
    fn indefinite_matrices_and_bad_structures_are_reported() {
        let mut m = BlockArrow::new(vec![vec![0, 1]], vec![2], 0).unwrap();
        m.add(0, 0, 1.0);
        m.add(1, 1, -1.0);
        m.add(2, 2, 1.0);
        assert!(m.solve(&DVector::from_element(3, 1.0)).is_none());
        assert!(BlockArrow::new(vec![vec![0, 1]], vec![1], 0).is_err());
        assert!(BlockArrow::new(vec![vec![0, 3]], vec![1], 0).is_err());
    }
}
