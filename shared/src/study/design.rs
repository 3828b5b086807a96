//! Orders of the systems over participants: the rows of a crossover
//! design, each a sequence of system indices (period 1 first).
//!
//! - [`williams`]: the balanced Latin square of Williams (1949). The first
//!   row is 1, 2, n, 3, n−1, 4, … (here 0-based: 0, 1, n−1, 2, n−2, …), and
//!   row i adds i to each entry, mod n. Every system then comes once in
//!   every period, and follows every other equally often: once over the n
//!   rows when n is even. When n is odd, n rows cannot balance the
//!   carry-over, so the design also takes each row reversed (2n rows, and
//!   each system follows every other twice).
//! - [`paper`]: what the paper did (Sec. V-A): HIT-IT and HIT-ITVT
//!   counterbalanced, half the participants each way. The paper does not
//!   say where the baselines came; this design puts them first, in the
//!   order given, and the plan file says so.
//! - [`fixed`]: one sequence, the order given.
//!
//! Participants take the sequences in turn: participant p (0-based) gets
//! sequence p mod the number of sequences ([`sequence_of`]).

/// A design: its sequences, each a permutation of `0..n`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Design {
    pub sequences: Vec<Vec<usize>>,
}

/// The Williams design for `n` systems (n ≥ 1).
pub fn williams(n: usize) -> Design {
    if n == 0 {
        return Design { sequences: Vec::new() };
    }
    // 0, 1, n-1, 2, n-2, ...: alternately the next from the bottom and from the top.
    let (mut low, mut high) = (1, n - 1);
    let mut first = vec![0];
    for j in 1..n {
        if j % 2 == 1 {
            first.push(low);
            low += 1;
        } else {
            first.push(high);
            high -= 1;
        }
    }
    let mut sequences: Vec<Vec<usize>> = (0..n).map(|i| first.iter().map(|s| (s + i) % n).collect()).collect();
    if n % 2 == 1 {
        let reversed: Vec<Vec<usize>> = sequences.iter().map(|row| row.iter().rev().copied().collect()).collect();
        sequences.extend(reversed);
    }
    Design { sequences }
}

/// The paper's order over `n` systems, of which `a` and `b` (indices) are
/// counterbalanced and the others come first, in index order: two sequences,
/// `a` before `b` and `b` before `a`.
pub fn paper(n: usize, a: usize, b: usize) -> Design {
    let first: Vec<usize> = (0..n).filter(|&s| s != a && s != b).collect();
    let with = |x: usize, y: usize| first.iter().copied().chain([x, y]).collect();
    Design { sequences: vec![with(a, b), with(b, a)] }
}

/// One sequence: `0..n` in order.
pub fn fixed(n: usize) -> Design {
    Design { sequences: vec![(0..n).collect()] }
}

/// The sequence of participant `participant` (0-based): they take the
/// sequences in turn.
pub fn sequence_of(participant: usize, sequences: usize) -> usize {
    participant % sequences.max(1)
}

impl Design {
    /// How often system `a` comes right before system `b`, over all sequences.
    pub fn follows(&self, a: usize, b: usize) -> usize {
        self.sequences.iter().map(|row| row.windows(2).filter(|w| w[0] == a && w[1] == b).count()).sum()
    }

    /// How often system `s` comes in period `period` (0-based).
    pub fn in_period(&self, s: usize, period: usize) -> usize {
        self.sequences.iter().filter(|row| row.get(period) == Some(&s)).count()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Williams's property: every system comes equally often in every
    /// period, and follows every other equally often (once for even n,
    /// twice for odd n over the reversed rows too).
    #[test]
    fn a_williams_design_is_balanced_for_first_order_carry_over() {
        for n in 1..=9 {
            let design = williams(n);
            let rows = if n % 2 == 0 { n } else { 2 * n };
            assert_eq!(design.sequences.len(), rows, "n = {n}");
            for row in &design.sequences {
                let mut sorted = row.clone();
                sorted.sort();
                assert_eq!(sorted, (0..n).collect::<Vec<_>>(), "a permutation: {row:?}");
            }
            let per_period = rows / n;
            for s in 0..n {
                for period in 0..n {
                    assert_eq!(design.in_period(s, period), per_period, "n = {n}: {s} in period {period}");
                }
            }
            let follows = if n % 2 == 0 { 1 } else { 2 };
            for a in 0..n {
                for b in (0..n).filter(|&b| b != a) {
                    assert_eq!(design.follows(a, b), follows, "n = {n}: {b} after {a}");
                }
            }
        }
    }

    #[test]
    fn the_first_row_is_the_textbook_one() {
        // 1, 2, n, 3, n-1, ... in 1-based terms.
        assert_eq!(williams(4).sequences[0], vec![0, 1, 3, 2]);
        assert_eq!(williams(4).sequences[1], vec![1, 2, 0, 3]);
        assert_eq!(williams(5).sequences[0], vec![0, 1, 4, 2, 3]);
        assert_eq!(williams(5).sequences[5], vec![3, 2, 4, 1, 0], "the first row reversed");
        assert_eq!(williams(2).sequences, vec![vec![0, 1], vec![1, 0]]);
    }

    #[test]
    fn the_papers_design_swaps_only_its_pair_after_the_others() {
        let design = paper(4, 2, 3);
        assert_eq!(design.sequences, vec![vec![0, 1, 2, 3], vec![0, 1, 3, 2]]);
        assert_eq!((design.follows(2, 3), design.follows(3, 2)), (1, 1));
        assert_eq!(fixed(3).sequences, vec![vec![0, 1, 2]]);
        let turns: Vec<usize> = (0..5).map(|p| sequence_of(p, 2)).collect();
        assert_eq!(turns, [0, 1, 0, 1, 0]);
    }
}
