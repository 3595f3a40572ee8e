//! Bit-packed binary image with a square-window morphological closing, for
//! [`crate::SegmentConfig::thin_close_px`]: one bit per pixel, so a 640-pixel row is 10 words and
//! a window's OR (AND) over `2r + 1` columns or rows is `2r + 1` word operations per word.

/// A `w` x `h` binary image, row-major, `words` 64-bit words per row; pixel `u` of a row is
/// bit `u % 64` of word `u / 64`. Bits beyond `w` are kept at zero between operations.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct BitMask {
    w: usize,
    h: usize,
    words: usize,
    bits: Vec<u64>,
}

impl BitMask {
    /// Packs `pixels` (`w * h`, row-major) through `set`. Full 64-pixel words go through a
    /// fixed-length loop, which compiles to vector compares and a move-mask.
    #[inline(always)]
    pub fn from_fn<T: Copy>(pixels: &[T], w: usize, h: usize, set: impl Fn(T) -> bool) -> BitMask {
        let words = w.div_ceil(64);
        let mut bits = vec![0u64; words * h];
        if w > 0 {
            for (row, out) in pixels.chunks_exact(w).zip(bits.chunks_exact_mut(words)) {
                let full = row.chunks_exact(64);
                let tail = full.remainder();
                let mut k = 0;
                for chunk in full {
                    let mut x = 0u64;
                    for (b, &p) in chunk.iter().enumerate() {
                        x |= u64::from(set(p)) << b;
                    }
                    out[k] = x;
                    k += 1;
                }
                if !tail.is_empty() {
                    let mut x = 0u64;
                    for (b, &p) in tail.iter().enumerate() {
                        x |= u64::from(set(p)) << b;
                    }
                    out[k] = x;
                }
            }
        }
        BitMask { w, h, words, bits }
    }

    #[cfg(test)]
    pub fn get(&self, u: usize, v: usize) -> bool {
        u < self.w && v < self.h && self.bits[v * self.words + u / 64] >> (u % 64) & 1 == 1
    }

    /// Closing (dilation, then erosion) by the `(2r + 1)`-pixel square. Outside the image
    /// counts as unset for the dilation and as set for the erosion, so the closing never
    /// removes a set pixel, at the border neither.
    pub fn close(&mut self, r: usize) {
        if r == 0 || self.w == 0 || self.h == 0 {
            return;
        }
        let mut tmp = vec![0u64; self.bits.len()];
        self.rows(r, true, &mut tmp);
        self.cols(r, true, &tmp);
        self.rows(r, false, &mut tmp);
        self.cols(r, false, &tmp);
        self.clear_padding();
    }

    /// Dilation by the `(2r + 1)`-pixel square (outside the image counts as unset).
    pub fn dilate(&mut self, r: usize) {
        if r == 0 || self.w == 0 || self.h == 0 {
            return;
        }
        let mut tmp = vec![0u64; self.bits.len()];
        self.rows(r, true, &mut tmp);
        self.cols(r, true, &tmp);
        self.clear_padding();
    }

    /// `self &= !other` (same size).
    pub fn and_not(&mut self, other: &BitMask) {
        for (a, &b) in self.bits.iter_mut().zip(&other.bits) {
            *a &= !b;
        }
    }

    /// Set pixels of `self` and not of `other` (same size), as indices `v * w + u`.
    pub fn added_over(&self, other: &BitMask, mut f: impl FnMut(usize)) {
        for (k, (&a, &b)) in self.bits.iter().zip(&other.bits).enumerate() {
            let mut x = a & !b;
            let (v, base) = (k / self.words, (k % self.words) * 64);
            while x != 0 {
                let b = x.trailing_zeros() as usize;
                f(v * self.w + base + b);
                x &= x - 1;
            }
        }
    }

    /// `self &= other` (same size).
    pub fn and(&mut self, other: &BitMask) {
        for (a, &b) in self.bits.iter_mut().zip(&other.bits) {
            *a &= b;
        }
    }

    /// Horizontal pass into `out`: OR (`grow`) or AND of each pixel's `2r + 1` row window,
    /// by doubling: windows of 1, 2, 4, ... pixels, then the last overlapping step, then the
    /// shift that centres the window.
    fn rows(&self, r: usize, grow: bool, out: &mut [u64]) {
        let n = self.words;
        // Beyond the row's ends (padding bits included): 0 for OR, all ones for AND. The row
        // sits in a buffer with `e` words of that on each side, so every window is inside.
        let edge = if grow { 0 } else { u64::MAX };
        let pad = self.padding();
        let e = r.div_ceil(64) + 1;
        let len = 2 * r + 1;
        let mut acc = vec![edge; n + 2 * e];
        let mut sh = vec![0u64; n + 2 * e];
        let op = |a: u64, b: u64| if grow { a | b } else { a & b };
        for (row, o) in self.bits.chunks_exact(n).zip(out.chunks_exact_mut(n)) {
            acc[e..e + n].copy_from_slice(row);
            acc[e + n - 1] = if grow {
                acc[e + n - 1] & !pad
            } else {
                acc[e + n - 1] | pad
            };
            // acc(x) = op over [x, x + span).
            let mut span = 1;
            while span * 2 <= len {
                shift_down(&acc, span, edge, &mut sh);
                for (a, &b) in acc.iter_mut().zip(&sh) {
                    *a = op(*a, b);
                }
                span *= 2;
            }
            if span < len {
                shift_down(&acc, len - span, edge, &mut sh);
                for (a, &b) in acc.iter_mut().zip(&sh) {
                    *a = op(*a, b);
                }
            }
            // out(u) = acc(u - r): the window [u - r, u + r].
            shift_up(&acc, r, edge, &mut sh);
            o.copy_from_slice(&sh[e..e + n]);
            acc[..e].fill(edge);
            acc[e + n..].fill(edge);
        }
    }

    /// Vertical pass from `src` into `self`: OR (`grow`) or AND over `2r + 1` rows, clipped
    /// to the image (the clipping is the border rule of [`BitMask::close`]).
    fn cols(&mut self, r: usize, grow: bool, src: &[u64]) {
        let n = self.words;
        for v in 0..self.h {
            let (a, b) = (v.saturating_sub(r), (v + r).min(self.h - 1));
            let out = &mut self.bits[v * n..(v + 1) * n];
            out.copy_from_slice(&src[a * n..(a + 1) * n]);
            for y in a + 1..=b {
                for (o, &s) in out.iter_mut().zip(&src[y * n..(y + 1) * n]) {
                    *o = if grow { *o | s } else { *o & s };
                }
            }
        }
    }

    /// The bits of the last word of a row that lie beyond `w`.
    fn padding(&self) -> u64 {
        match self.w % 64 {
            0 => 0,
            m => u64::MAX << m,
        }
    }

    fn clear_padding(&mut self) {
        let pad = self.padding();
        for row in self.bits.chunks_exact_mut(self.words) {
            if let Some(last) = row.last_mut() {
                *last &= !pad;
            }
        }
    }
}

/// `out` bit `u` = `row` bit `u + d`; bits from beyond the row are `edge`'s.
fn shift_down(row: &[u64], d: usize, edge: u64, out: &mut [u64]) {
    let n = row.len() as isize;
    let word = |k: isize| if k < n { row[k as usize] } else { edge };
    let (q, rem) = ((d / 64) as isize, (d % 64) as u32);
    for (k, o) in out.iter_mut().enumerate() {
        let k = k as isize + q;
        *o = if rem == 0 {
            word(k)
        } else {
            (word(k) >> rem) | (word(k + 1) << (64 - rem))
        };
    }
}

/// `out` bit `u` = `row` bit `u - d`; bits from before the row are `edge`'s.
fn shift_up(row: &[u64], d: usize, edge: u64, out: &mut [u64]) {
    let word = |k: isize| if k >= 0 { row[k as usize] } else { edge };
    let (q, rem) = ((d / 64) as isize, (d % 64) as u32);
    for (k, o) in out.iter_mut().enumerate() {
        let k = k as isize - q;
        *o = if rem == 0 {
            word(k)
        } else {
            (word(k) << rem) | (word(k - 1) >> (64 - rem))
        };
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// The closing computed pixel by pixel, with the same border rule.
    fn naive_close(m: &[bool], w: usize, h: usize, r: usize) -> Vec<bool> {
        let ri = r as isize;
        let at = |img: &[bool], u: isize, v: isize, outside: bool| {
            if u < 0 || v < 0 || u >= w as isize || v >= h as isize {
                outside
            } else {
                img[v as usize * w + u as usize]
            }
        };
        let mut d = vec![false; w * h];
        for v in 0..h as isize {
            for u in 0..w as isize {
                d[v as usize * w + u as usize] =
                    (-ri..=ri).any(|dv| (-ri..=ri).any(|du| at(m, u + du, v + dv, false)));
            }
        }
        let mut e = vec![false; w * h];
        for v in 0..h as isize {
            for u in 0..w as isize {
                e[v as usize * w + u as usize] =
                    (-ri..=ri).all(|dv| (-ri..=ri).all(|du| at(&d, u + du, v + dv, true)));
            }
        }
        e
    }

    #[test]
    fn closing_matches_the_pixel_definition() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        for &(w, h) in &[(1, 1), (5, 3), (64, 4), (65, 7), (130, 9), (200, 11)] {
            for &r in &[1usize, 2, 5, 9, 70] {
                for density in [0.05, 0.3, 0.7] {
                    let m: Vec<bool> = (0..w * h).map(|_| rng.random_bool(density)).collect();
                    let mut b = BitMask::from_fn(&m, w, h, |x| x);
                    b.close(r);
                    let want = naive_close(&m, w, h, r);
                    for v in 0..h {
                        for u in 0..w {
                            assert_eq!(
                                b.get(u, v),
                                want[v * w + u],
                                "w {w} h {h} r {r} density {density} at ({u}, {v})"
                            );
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn dilation_matches_the_pixel_definition() {
        let mut rng = ChaCha8Rng::seed_from_u64(8);
        for &(w, h) in &[(3, 2), (64, 5), (131, 6)] {
            for &r in &[1usize, 4, 66] {
                let m: Vec<bool> = (0..w * h).map(|_| rng.random_bool(0.05)).collect();
                let mut b = BitMask::from_fn(&m, w, h, |x| x);
                b.dilate(r);
                for v in 0..h {
                    for u in 0..w {
                        let want = (v.saturating_sub(r)..=(v + r).min(h - 1)).any(|y| {
                            (u.saturating_sub(r)..=(u + r).min(w - 1)).any(|x| m[y * w + x])
                        });
                        assert_eq!(b.get(u, v), want, "w {w} h {h} r {r} at ({u}, {v})");
                    }
                }
            }
        }
    }

    #[test]
    fn closing_bridges_gaps_up_to_its_width_only() {
        // Two 3-pixel blocks on a row, a gap of g pixels: a closing by r fills it iff g <= 2r.
        for g in 1..12 {
            let w = 6 + g + 6;
            let m: Vec<bool> = (0..w)
                .map(|u| (3..6).contains(&u) || (6 + g..9 + g).contains(&u))
                .collect();
            let mut b = BitMask::from_fn(&m, w, 1, |x| x);
            b.close(3);
            let filled = (6..6 + g).all(|u| b.get(u, 0));
            assert_eq!(filled, g <= 6, "gap {g}");
        }
    }

    #[test]
    fn added_over_lists_new_pixels() {
        let w = 70;
        let a: Vec<bool> = (0..w * 2).map(|i| i % 3 == 0).collect();
        let b: Vec<bool> = (0..w * 2).map(|i| i % 6 == 0).collect();
        let (ma, mb) = (
            BitMask::from_fn(&a, w, 2, |x| x),
            BitMask::from_fn(&b, w, 2, |x| x),
        );
        let mut got = Vec::new();
        ma.added_over(&mb, |i| got.push(i));
        let want: Vec<usize> = (0..w * 2).filter(|&i| a[i] && !b[i]).collect();
        assert_eq!(got, want);
    }
}
