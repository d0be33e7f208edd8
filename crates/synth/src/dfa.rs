//! Deterministic finite automata of scLTL formulas, by formula progression.
//!
//! A state of the construction is a formula in disjunctive normal form over *obligations*
//! (literals, `X`-bodies and `U`-subformulas of the original formula, hash-consed): reading
//! a letter `a` progresses every obligation,
//!
//! - `prog(p, a) = true` if `p ∈ a` else `false` (dually for `¬p`),
//! - `prog(ψ₁ ∧ ψ₂, a) = prog(ψ₁, a) ∧ prog(ψ₂, a)`, likewise `∨`,
//! - `prog(X ψ, a) = ψ`,
//! - `prog(ψ₁ U ψ₂, a) = prog(ψ₂, a) ∨ (prog(ψ₁, a) ∧ ψ₁ U ψ₂)`,
//!
//! and renormalises (sorted clauses, absorption). The set of such DNFs is finite, so the
//! breadth-first construction terminates. The state `true` (the empty clause) is accepting,
//! `false` is a sink. Moore's partition refinement then minimises the automaton, and every
//! state from which no accepting state is reachable is identified as a sink (value 0).
//!
//! The automaton accepts exactly the good (informative) prefixes of the formula
//! ([`crate::scltl::Formula::is_good_prefix`]); accepting states are absorbing.
//!
//! Bounds: a formula's automaton may have at most [`MAX_STATES`] states and
//! [`MAX_TRANSITIONS`] transitions (states × letters) during the construction; a formula
//! whose automaton would be larger (e.g. `F (a & X X … X b)`, which must remember the last
//! positions where `a` held) is refused with both caps, the formula's size and the number of
//! propositions named, as soon as the construction reaches the cap. Every step is
//! (quasi-)linear in the transitions it produces: the progression of an obligation on a
//! letter is computed once (memoised, over the letter's bits that the formula reads),
//! normalisation indexes clauses by their least obligation, minimisation is the
//! O(m log n) partition refinement of Valmari and Lehtinen, and the SCCs come from an
//! iterative Tarjan.

use std::collections::BTreeMap;

use gmdp_core::{DfaStateId, Letter};

use crate::error::SynthError;
use crate::scltl::Formula;

/// At most this many propositions for an explicit alphabet (65 536 letters).
pub const MAX_PROPOSITIONS: usize = 16;

/// At most this many states in an automaton (formula automata during their construction,
/// hand-written ones as given).
pub const MAX_STATES: usize = 4096;

/// At most this many transitions (states × letters) in an automaton.
pub const MAX_TRANSITIONS: usize = 1 << 22;

/// The role of a DFA state in synthesis.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum StateKind {
    /// The specification is satisfied (value 1, absorbing).
    Accepting,
    /// No accepting state is reachable any more (value 0).
    Sink,
    /// Anything else: synthesis computes a value field for it.
    Active,
}

/// One strongly connected component of the active part of a DFA.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Scc {
    /// Its states, ascending.
    pub states: Vec<DfaStateId>,
    /// Whether it has a cycle (more than one state, or a self-loop): then value iteration
    /// must iterate inside it; otherwise one backup per state is exact.
    pub cyclic: bool,
}

/// A complete DFA over the letters `0 .. 2^n_props` (bit `k` = proposition `k`).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Dfa {
    propositions: Vec<String>,
    n_letters: usize,
    next: Vec<DfaStateId>,
    initial: DfaStateId,
    kinds: Vec<StateKind>,
    descriptions: Vec<String>,
}

impl Dfa {
    /// Parses `text` and builds the minimal DFA of its good prefixes over `propositions`
    /// (bit order of the letters; usually the labelling's propositions).
    pub fn from_formula_text(text: &str, propositions: &[String]) -> Result<Dfa, SynthError> {
        Self::from_formula(&Formula::parse(text)?, propositions)
    }

    /// The minimal DFA of the good prefixes of `formula` over `propositions`.
    ///
    /// Propositions that the formula does not name are allowed (the transitions ignore them);
    /// a name the list lacks is an error.
    pub fn from_formula(formula: &Formula, propositions: &[String]) -> Result<Dfa, SynthError> {
        if propositions.len() > MAX_PROPOSITIONS {
            return Err(SynthError::TooManyPropositions {
                count: propositions.len(),
                max: MAX_PROPOSITIONS,
            });
        }
        let depth = formula.depth();
        if depth > crate::scltl::MAX_DEPTH {
            return Err(SynthError::FormulaTooDeep { depth, max: crate::scltl::MAX_DEPTH });
        }
        for name in formula.propositions() {
            if !propositions.contains(&name) {
                return Err(SynthError::UnknownProposition {
                    name,
                    known: propositions.join(", "),
                });
            }
        }
        let n_letters = 1usize << propositions.len();
        let too_large = |states: usize| SynthError::AutomatonTooLarge {
            states,
            max_states: MAX_STATES,
            max_transitions: MAX_TRANSITIONS,
            formula_size: formula.size(),
            propositions: propositions.len(),
        };
        let mut arena = Arena::default();
        let root = arena.intern(formula, propositions);
        let initial = arena.defer(root);
        // Only the letter bits the formula reads matter: successors are computed once per
        // distinct masked letter and copied to the others.
        let used: Letter = arena
            .nodes
            .iter()
            .filter_map(|n| match n {
                Node::Lit { bit, .. } => Some(1 << bit),
                _ => None,
            })
            .fold(0, |m, b| m | b);
        let masked: Vec<Letter> = (0..n_letters).map(|a| a as Letter & used).collect();
        // Breadth-first construction over DNF states.
        let mut index: BTreeMap<Dnf, usize> = BTreeMap::new();
        let mut states: Vec<Dnf> = Vec::new();
        index.insert(initial.clone(), 0);
        states.push(initial);
        let mut next: Vec<usize> = Vec::new();
        let mut succ_of_masked: BTreeMap<Letter, usize> = BTreeMap::new();
        let mut cursor = 0;
        while cursor < states.len() {
            if (cursor + 1).saturating_mul(n_letters) > MAX_TRANSITIONS {
                return Err(too_large(states.len()));
            }
            let state = states[cursor].clone();
            succ_of_masked.clear();
            for &letter in &masked {
                let id = match succ_of_masked.get(&letter) {
                    Some(&id) => id,
                    None => {
                        let succ = arena.progress_state(&state, letter);
                        let id = match index.get(&succ) {
                            Some(&id) => id,
                            None => {
                                if states.len() >= MAX_STATES {
                                    return Err(too_large(states.len() + 1));
                                }
                                let id = states.len();
                                index.insert(succ.clone(), id);
                                states.push(succ);
                                id
                            }
                        };
                        succ_of_masked.insert(letter, id);
                        id
                    }
                };
                next.push(id);
            }
            cursor += 1;
        }
        let accepting: Vec<bool> = states.iter().map(is_true).collect();
        // Descriptions only of the states that survive minimisation (a description can be
        // as long as the formula).
        Ok(Self::minimised(propositions.to_vec(), n_letters, &next, 0, &accepting, &|q| {
            arena.describe_dnf(&states[q])
        }))
    }

    /// A hand-written DFA: `next(q, a)` for every state `q < n_states` and letter
    /// `a < 2^propositions.len()`. Accepting states are absorbing for synthesis (reaching one
    /// satisfies the specification); sinks are identified by reachability. The states keep
    /// their numbering (no minimisation).
    pub fn from_transitions(
        propositions: Vec<String>,
        n_states: usize,
        initial: DfaStateId,
        accepting: &[DfaStateId],
        mut next: impl FnMut(DfaStateId, Letter) -> DfaStateId,
    ) -> Result<Dfa, SynthError> {
        if propositions.len() > MAX_PROPOSITIONS {
            return Err(SynthError::TooManyPropositions {
                count: propositions.len(),
                max: MAX_PROPOSITIONS,
            });
        }
        if n_states == 0 || initial.index() >= n_states {
            return Err(SynthError::BadAutomaton {
                what: format!("initial state {initial} out of range for {n_states} states"),
            });
        }
        let n_letters = 1usize << propositions.len();
        if n_states > MAX_STATES || n_states.saturating_mul(n_letters) > MAX_TRANSITIONS {
            return Err(SynthError::BadAutomaton {
                what: format!(
                    "{n_states} states over {n_letters} letters; at most {MAX_STATES} states and {MAX_TRANSITIONS} transitions"
                ),
            });
        }
        let mut table = Vec::with_capacity(n_states * n_letters);
        for q in 0..n_states {
            for a in 0..n_letters {
                let t = next(DfaStateId::new(q), a as Letter);
                if t.index() >= n_states {
                    return Err(SynthError::BadAutomaton {
                        what: format!(
                            "transition from state {q} on letter {a:#b} to state {t}, but there are {n_states} states"
                        ),
                    });
                }
                table.push(t);
            }
        }
        let mut acc = vec![false; n_states];
        for &q in accepting {
            if q.index() >= n_states {
                return Err(SynthError::BadAutomaton {
                    what: format!("accepting state {q} out of range for {n_states} states"),
                });
            }
            acc[q.index()] = true;
        }
        // Accepting states are absorbing.
        for q in 0..n_states {
            if acc[q] {
                for a in 0..n_letters {
                    table[q * n_letters + a] = DfaStateId::new(q);
                }
            }
        }
        let kinds = classify(n_letters, &table, &acc);
        let descriptions = (0..n_states).map(|q| format!("q{q}")).collect();
        Ok(Dfa { propositions, n_letters, next: table, initial, kinds, descriptions })
    }

    fn minimised(
        propositions: Vec<String>,
        n_letters: usize,
        next: &[usize],
        initial: usize,
        accepting: &[bool],
        describe: &dyn Fn(usize) -> String,
    ) -> Dfa {
        let n = accepting.len();
        let (class, n_classes) = refine_partition(n_letters, next, accepting);
        // Renumber classes breadth-first from the initial class (canonical numbering).
        let mut rep = vec![usize::MAX; n_classes];
        for q in (0..n).rev() {
            rep[class[q]] = q;
        }
        let mut order = vec![usize::MAX; n_classes];
        let mut queue = vec![class[initial]];
        order[class[initial]] = 0;
        let mut head = 0;
        while head < queue.len() {
            let c = queue[head];
            head += 1;
            for a in 0..n_letters {
                let t = class[next[rep[c] * n_letters + a]];
                if order[t] == usize::MAX {
                    order[t] = queue.len();
                    queue.push(t);
                }
            }
        }
        let m = queue.len();
        let mut table = Vec::with_capacity(m * n_letters);
        let mut acc = Vec::with_capacity(m);
        let mut desc = Vec::with_capacity(m);
        for &c in &queue {
            let q = rep[c];
            for a in 0..n_letters {
                table.push(DfaStateId::new(order[class[next[q * n_letters + a]]]));
            }
            acc.push(accepting[q]);
            desc.push(describe(q));
        }
        let kinds = classify(n_letters, &table, &acc);
        Dfa {
            propositions,
            n_letters,
            next: table,
            initial: DfaStateId::new(0),
            kinds,
            descriptions: desc,
        }
    }

    /// The propositions, in bit order.
    pub fn propositions(&self) -> &[String] {
        &self.propositions
    }

    /// Number of states.
    pub fn n_states(&self) -> usize {
        self.kinds.len()
    }

    /// Number of letters, `2^n_props`.
    pub fn n_letters(&self) -> usize {
        self.n_letters
    }

    /// The initial state.
    pub fn initial(&self) -> DfaStateId {
        self.initial
    }

    /// `τ(q, a)`.
    ///
    /// # Panics
    /// If `q` or `a` is out of range.
    #[inline]
    pub fn next(&self, q: DfaStateId, a: Letter) -> DfaStateId {
        assert!((a as usize) < self.n_letters, "letter {a:#b} outside the alphabet");
        self.next[q.index() * self.n_letters + a as usize]
    }

    /// The role of `q`.
    pub fn kind(&self, q: DfaStateId) -> StateKind {
        self.kinds[q.index()]
    }

    /// A readable description of `q` (its remaining obligation, for progression automata).
    pub fn describe(&self, q: DfaStateId) -> &str {
        &self.descriptions[q.index()]
    }

    /// Whether some prefix of `word` reaches an accepting state (from the initial state).
    pub fn accepts(&self, word: &[Letter]) -> bool {
        let mut q = self.initial;
        if self.kind(q) == StateKind::Accepting {
            return true;
        }
        for &a in word {
            q = self.next(q, a);
            if self.kind(q) == StateKind::Accepting {
                return true;
            }
        }
        false
    }

    /// The DFA state after reading `word`.
    pub fn run(&self, word: &[Letter]) -> DfaStateId {
        word.iter().fold(self.initial, |q, &a| self.next(q, a))
    }

    /// The active states reachable from the initial state, grouped into strongly connected
    /// components in reverse topological order (every SCC comes after the SCCs it leads to).
    pub fn sweep_order(&self) -> Vec<Scc> {
        let n = self.n_states();
        let mut reach = vec![false; n];
        let mut stack = vec![self.initial];
        reach[self.initial.index()] = true;
        while let Some(q) = stack.pop() {
            if self.kind(q) != StateKind::Active {
                continue;
            }
            for a in 0..self.n_letters {
                let t = self.next(q, a as Letter);
                if !reach[t.index()] {
                    reach[t.index()] = true;
                    stack.push(t);
                }
            }
        }
        let active: Vec<bool> =
            (0..n).map(|q| reach[q] && self.kinds[q] == StateKind::Active).collect();
        let mut succ: Vec<Vec<usize>> = vec![Vec::new(); n];
        let mut seen = vec![usize::MAX; n];
        for q in 0..n {
            if !active[q] {
                continue;
            }
            for a in 0..self.n_letters {
                let t = self.next[q * self.n_letters + a].index();
                if active[t] && seen[t] != q {
                    seen[t] = q;
                    succ[q].push(t);
                }
            }
            succ[q].sort_unstable();
        }
        tarjan(&succ, &active)
            .into_iter()
            .map(|mut states| {
                states.sort_unstable();
                let cyclic = states.len() > 1 || succ[states[0]].binary_search(&states[0]).is_ok();
                Scc { states: states.into_iter().map(DfaStateId::new).collect(), cyclic }
            })
            .collect()
    }
}

fn classify(n_letters: usize, table: &[DfaStateId], accepting: &[bool]) -> Vec<StateKind> {
    let n = accepting.len();
    // Backward reachability from the accepting states.
    let mut pred: Vec<Vec<usize>> = vec![Vec::new(); n];
    for q in 0..n {
        for a in 0..n_letters {
            pred[table[q * n_letters + a].index()].push(q);
        }
    }
    let mut live = accepting.to_vec();
    let mut stack: Vec<usize> = (0..n).filter(|&q| accepting[q]).collect();
    while let Some(q) = stack.pop() {
        for &p in &pred[q] {
            if !live[p] {
                live[p] = true;
                stack.push(p);
            }
        }
    }
    (0..n)
        .map(|q| {
            if accepting[q] {
                StateKind::Accepting
            } else if live[q] {
                StateKind::Active
            } else {
                StateKind::Sink
            }
        })
        .collect()
}

/// Tarjan's SCC algorithm without recursion (an explicit stack of `(state, next
/// successor)` frames), over the states marked in `include`, roots in increasing order.
/// The components come out in reverse topological order, each in the order the recursive
/// algorithm would pop it.
fn tarjan(succ: &[Vec<usize>], include: &[bool]) -> Vec<Vec<usize>> {
    let n = succ.len();
    let mut index = vec![usize::MAX; n];
    let mut low = vec![0; n];
    let mut on_stack = vec![false; n];
    let mut stack: Vec<usize> = Vec::new();
    let mut frames: Vec<(usize, usize)> = Vec::new();
    let mut counter = 0;
    let mut out = Vec::new();
    for root in 0..n {
        if !include[root] || index[root] != usize::MAX {
            continue;
        }
        index[root] = counter;
        low[root] = counter;
        counter += 1;
        stack.push(root);
        on_stack[root] = true;
        frames.push((root, 0));
        while let Some(&mut (v, ref mut k)) = frames.last_mut() {
            if *k < succ[v].len() {
                let w = succ[v][*k];
                *k += 1;
                if index[w] == usize::MAX {
                    index[w] = counter;
                    low[w] = counter;
                    counter += 1;
                    stack.push(w);
                    on_stack[w] = true;
                    frames.push((w, 0));
                } else if on_stack[w] {
                    low[v] = low[v].min(index[w]);
                }
                continue;
            }
            frames.pop();
            if let Some(&(parent, _)) = frames.last() {
                low[parent] = low[parent].min(low[v]);
            }
            if low[v] == index[v] {
                let mut comp = Vec::new();
                while let Some(w) = stack.pop() {
                    on_stack[w] = false;
                    comp.push(w);
                    if w == v {
                        break;
                    }
                }
                out.push(comp);
            }
        }
    }
    out
}

/// The coarsest partition of the states of a complete DFA (`next[q · n_letters + a]`) that
/// separates accepting from non-accepting states and is compatible with the transitions:
/// the partition refinement of Valmari and Lehtinen ("Efficient minimization of DFAs with
/// partial transition functions", 2008; "Fast brief practical DFA minimization", 2012),
/// O(m log n) for m transitions. Returns each state's class and the number of classes (the
/// class numbers are arbitrary; the caller renumbers them canonically).
fn refine_partition(n_letters: usize, next: &[usize], accepting: &[bool]) -> (Vec<usize>, usize) {
    let n = accepting.len();
    let m = n * n_letters;
    // Transition t = q · n_letters + a: tail q, label a, head next[t].
    let tail = |t: usize| t / n_letters;
    let label = |t: usize| t % n_letters;
    let mut blocks = Refinable::new(n);
    let mut cords = Refinable::new(m);
    // Worksets shared by both partitions (sized for the larger).
    let mut marked = vec![0usize; m.max(n) + 1];
    let mut touched: Vec<usize> = Vec::new();
    // Initial partition: accepting states form their own block.
    for q in 0..n {
        if accepting[q] {
            blocks.mark(q, &mut marked, &mut touched);
        }
    }
    blocks.split(&mut marked, &mut touched);
    // Transitions grouped by label (one cord per letter).
    if m > 0 {
        cords.elems.sort_by_key(|&t| label(t));
        for (i, &t) in cords.elems.iter().enumerate() {
            cords.loc[t] = i;
        }
        cords.sets = 0;
        let mut start = 0;
        for i in 0..=m {
            if i == m || (i > start && label(cords.elems[i]) != label(cords.elems[start])) {
                let s = cords.sets;
                cords.first[s] = start;
                cords.past[s] = i;
                for j in start..i {
                    cords.set[cords.elems[j]] = s;
                }
                cords.sets += 1;
                start = i;
            }
        }
    }
    // Incoming transitions of each state (by head).
    let mut in_start = vec![0usize; n + 1];
    for &h in next {
        in_start[h + 1] += 1;
    }
    for q in 0..n {
        in_start[q + 1] += in_start[q];
    }
    let mut incoming = vec![0usize; m];
    let mut fill = in_start.clone();
    for (t, &h) in next.iter().enumerate() {
        incoming[fill[h]] = t;
        fill[h] += 1;
    }
    let (mut b, mut c) = (1, 0);
    while c < cords.sets {
        for i in cords.first[c]..cords.past[c] {
            blocks.mark(tail(cords.elems[i]), &mut marked, &mut touched);
        }
        blocks.split(&mut marked, &mut touched);
        c += 1;
        while b < blocks.sets {
            for i in blocks.first[b]..blocks.past[b] {
                let q = blocks.elems[i];
                for &t in &incoming[in_start[q]..in_start[q + 1]] {
                    cords.mark(t, &mut marked, &mut touched);
                }
            }
            cords.split(&mut marked, &mut touched);
            b += 1;
        }
    }
    let sets = blocks.sets;
    (blocks.set, sets)
}

/// A refinable partition of `0..n` (Valmari–Lehtinen): the elements of set `s` are
/// `elems[first[s]..past[s]]`, `loc[e]` is the position of `e`, `set[e]` its set.
struct Refinable {
    sets: usize,
    elems: Vec<usize>,
    loc: Vec<usize>,
    set: Vec<usize>,
    first: Vec<usize>,
    past: Vec<usize>,
}

impl Refinable {
    fn new(n: usize) -> Self {
        let mut first = vec![0; n.max(1)];
        let mut past = vec![0; n.max(1)];
        past[0] = n;
        first[0] = 0;
        Self {
            sets: usize::from(n > 0),
            elems: (0..n).collect(),
            loc: (0..n).collect(),
            set: vec![0; n],
            first,
            past,
        }
    }

    /// Moves `e` to the marked front part of its set.
    fn mark(&mut self, e: usize, marked: &mut [usize], touched: &mut Vec<usize>) {
        let s = self.set[e];
        let i = self.loc[e];
        let j = self.first[s] + marked[s];
        if i < j {
            return; // already marked
        }
        self.elems[i] = self.elems[j];
        self.loc[self.elems[i]] = i;
        self.elems[j] = e;
        self.loc[e] = j;
        if marked[s] == 0 {
            touched.push(s);
        }
        marked[s] += 1;
    }

    /// Splits every touched set into its marked and unmarked parts (the smaller part gets
    /// the new set number).
    fn split(&mut self, marked: &mut [usize], touched: &mut Vec<usize>) {
        while let Some(s) = touched.pop() {
            let j = self.first[s] + marked[s];
            if j == self.past[s] {
                marked[s] = 0;
                continue;
            }
            let z = self.sets;
            if marked[s] <= self.past[s] - j {
                self.first[z] = self.first[s];
                self.past[z] = j;
                self.first[s] = j;
            } else {
                self.past[z] = self.past[s];
                self.first[z] = j;
                self.past[s] = j;
            }
            for i in self.first[z]..self.past[z] {
                self.set[self.elems[i]] = z;
            }
            marked[s] = 0;
            marked[z] = 0;
            self.sets += 1;
        }
    }
}

/// A DNF: sorted clauses (sorted obligation ids), no clause a superset of another.
/// `[]` is false, `[[]]` is true.
type Dnf = Vec<Vec<usize>>;

fn is_true(d: &Dnf) -> bool {
    d.len() == 1 && d[0].is_empty()
}

fn normalise(mut d: Dnf) -> Dnf {
    for c in d.iter_mut() {
        c.sort_unstable();
        c.dedup();
    }
    d.sort_by(|x, y| x.len().cmp(&y.len()).then_with(|| x.cmp(y)));
    d.dedup();
    if d.first().is_some_and(|c| c.is_empty()) {
        // `true` absorbs every other clause.
        return vec![vec![]];
    }
    // Absorption: only a strictly shorter clause can absorb another (equal ones are gone);
    // with one clause length there is nothing to do.
    if d.first().map(Vec::len) == d.last().map(Vec::len) {
        return d;
    }
    // A kept clause that is a subset of `c` has its least obligation in `c`, so only the
    // kept clauses indexed under an obligation of `c` are candidates.
    let mut by_least: BTreeMap<usize, Vec<usize>> = BTreeMap::new();
    let mut out: Dnf = Vec::with_capacity(d.len());
    for c in d {
        let absorbed = c.iter().any(|o| {
            by_least.get(o).is_some_and(|kept| kept.iter().any(|&k| is_subset(&out[k], &c)))
        });
        if !absorbed {
            by_least.entry(c[0]).or_default().push(out.len());
            out.push(c);
        }
    }
    out
}

fn is_subset(small: &[usize], big: &[usize]) -> bool {
    let mut j = 0;
    for &x in small {
        while j < big.len() && big[j] < x {
            j += 1;
        }
        if j == big.len() || big[j] != x {
            return false;
        }
        j += 1;
    }
    true
}

fn dnf_or(mut a: Dnf, b: Dnf) -> Dnf {
    a.extend(b);
    normalise(a)
}

fn dnf_and(a: &Dnf, b: &Dnf) -> Dnf {
    let mut out = Vec::with_capacity(a.len() * b.len());
    for x in a {
        for y in b {
            let mut c = x.clone();
            c.extend_from_slice(y);
            out.push(c);
        }
    }
    normalise(out)
}

#[derive(Clone, Debug, PartialEq, Eq, PartialOrd, Ord)]
enum Node {
    True,
    Lit { bit: u32, positive: bool },
    And(usize, usize),
    Or(usize, usize),
    Next(usize),
    Until(usize, usize),
}

#[derive(Default)]
struct Arena {
    nodes: Vec<Node>,
    /// `progress(node, letter)`, computed once per (letter, node).
    progressed: std::cell::RefCell<BTreeMap<(Letter, usize), std::rc::Rc<Dnf>>>,
    /// Whether a node holds on every word from its first position on, syntactically
    /// (`true`, `X` of such, `U` with such a right side, `∧`/`∨` of such).
    trivially_true: Vec<bool>,
    ids: BTreeMap<Node, usize>,
    names: Vec<String>,
}

impl Arena {
    fn add(&mut self, node: Node) -> usize {
        if let Some(&id) = self.ids.get(&node) {
            return id;
        }
        let id = self.nodes.len();
        let t = &self.trivially_true;
        let trivial = match node {
            Node::True => true,
            Node::Lit { .. } => false,
            Node::And(a, b) => t[a] && t[b],
            Node::Or(a, b) => t[a] || t[b],
            Node::Next(a) => t[a],
            Node::Until(_, b) => t[b],
        };
        self.trivially_true.push(trivial);
        self.nodes.push(node.clone());
        self.ids.insert(node, id);
        id
    }

    fn intern(&mut self, f: &Formula, props: &[String]) -> usize {
        if self.names.is_empty() {
            self.names = props.to_vec();
        }
        let bit = |p: &String| props.iter().position(|q| q == p).expect("checked") as u32;
        let node = match f {
            Formula::True => Node::True,
            Formula::Prop(p) => Node::Lit { bit: bit(p), positive: true },
            Formula::NotProp(p) => Node::Lit { bit: bit(p), positive: false },
            Formula::And(a, b) => Node::And(self.intern(a, props), self.intern(b, props)),
            Formula::Or(a, b) => Node::Or(self.intern(a, props), self.intern(b, props)),
            Formula::Next(a) => Node::Next(self.intern(a, props)),
            Formula::Until(a, b) => Node::Until(self.intern(a, props), self.intern(b, props)),
            Formula::Eventually(b) => {
                let t = self.add(Node::True);
                Node::Until(t, self.intern(b, props))
            }
        };
        self.add(node)
    }

    /// The DNF of an obligation that starts at the next letter.
    fn defer(&self, id: usize) -> Dnf {
        if self.trivially_true[id] {
            return vec![vec![]];
        }
        match self.nodes[id] {
            Node::True => vec![vec![]],
            Node::And(a, b) => dnf_and(&self.defer(a), &self.defer(b)),
            Node::Or(a, b) => dnf_or(self.defer(a), self.defer(b)),
            Node::Lit { .. } | Node::Next(_) | Node::Until(..) => vec![vec![id]],
        }
    }

    /// `prog(id, letter)` (module docs), memoised.
    fn progress(&self, id: usize, letter: Letter) -> std::rc::Rc<Dnf> {
        if let Some(d) = self.progressed.borrow().get(&(letter, id)) {
            return d.clone();
        }
        let d = match self.nodes[id] {
            Node::True => vec![vec![]],
            Node::Lit { bit, positive } => {
                if (letter & (1 << bit) != 0) == positive {
                    vec![vec![]]
                } else {
                    vec![]
                }
            }
            Node::And(a, b) => dnf_and(&self.progress(a, letter), &self.progress(b, letter)),
            Node::Or(a, b) => {
                dnf_or(self.progress(a, letter).as_ref().clone(), self.progress(b, letter).to_vec())
            }
            Node::Next(a) => self.defer(a),
            Node::Until(a, b) => {
                let stay = dnf_and(&self.progress(a, letter), &vec![vec![id]]);
                dnf_or(self.progress(b, letter).as_ref().clone(), stay)
            }
        };
        let d = std::rc::Rc::new(d);
        self.progressed.borrow_mut().insert((letter, id), d.clone());
        d
    }

    fn progress_state(&self, state: &Dnf, letter: Letter) -> Dnf {
        let mut out: Dnf = Vec::new();
        for clause in state {
            if let [ob] = clause.as_slice() {
                out.extend(self.progress(*ob, letter).iter().cloned());
                continue;
            }
            let mut acc: Dnf = vec![vec![]];
            for &ob in clause {
                acc = dnf_and(&acc, &self.progress(ob, letter));
                if acc.is_empty() {
                    break;
                }
            }
            out.extend(acc);
        }
        normalise(out)
    }

    fn describe_node(&self, id: usize) -> String {
        match &self.nodes[id] {
            Node::True => "true".into(),
            Node::Lit { bit, positive } => {
                format!("{}{}", if *positive { "" } else { "!" }, self.names[*bit as usize])
            }
            Node::And(a, b) => format!("({} & {})", self.describe_node(*a), self.describe_node(*b)),
            Node::Or(a, b) => format!("({} | {})", self.describe_node(*a), self.describe_node(*b)),
            Node::Next(a) => format!("X {}", self.describe_node(*a)),
            Node::Until(a, b) => {
                if self.nodes[*a] == Node::True {
                    format!("F {}", self.describe_node(*b))
                } else {
                    format!("({} U {})", self.describe_node(*a), self.describe_node(*b))
                }
            }
        }
    }

    /// The obligation a state stands for, as a formula that holds on the rest of the word.
    fn describe_dnf(&self, d: &Dnf) -> String {
        if d.is_empty() {
            return "false".into();
        }
        d.iter()
            .map(|c| {
                if c.is_empty() {
                    "true".to_string()
                } else {
                    // A deferred obligation `ψ` must hold from the *next* letter on.
                    let parts: Vec<String> = c.iter().map(|&o| self.describe_node(o)).collect();
                    format!("X ({})", parts.join(" & "))
                }
            })
            .collect::<Vec<_>>()
            .join(" | ")
    }
}

/// Invariants: a proposition that must hold at every step until the specification is
/// satisfied.
impl Dfa {
    /// The product of this automaton with the invariant "`name` holds at every step until
    /// acceptance": the propositions gain `name` as the new highest bit; a letter with that
    /// bit moves as before (the bit ignored), a letter without it leads to a sink, also from
    /// the step that would accept (the state must satisfy the invariant when the
    /// specification is decided). Accepting states stay absorbing.
    ///
    /// The synthesis of a model file uses it with the domain proposition, so that leaving the
    /// state space is a violation like any other (docs/soundness.md, "the robust domain").
    ///
    /// # Errors
    /// If `name` is already a proposition, or the alphabet would exceed
    /// [`MAX_PROPOSITIONS`].
    pub fn with_invariant(&self, name: &str) -> Result<Dfa, SynthError> {
        if self.propositions.iter().any(|p| p == name) {
            return Err(SynthError::BadAutomaton {
                what: format!("the invariant '{name}' is already a proposition"),
            });
        }
        let mut propositions = self.propositions.clone();
        propositions.push(name.to_string());
        let bit: Letter = 1 << self.propositions.len();
        let sink = DfaStateId::new(self.n_states());
        let accepting: Vec<DfaStateId> = (0..self.n_states())
            .map(DfaStateId::new)
            .filter(|&q| self.kind(q) == StateKind::Accepting)
            .collect();
        let mut dfa = Dfa::from_transitions(
            propositions,
            self.n_states() + 1,
            self.initial,
            &accepting,
            |q, a| {
                if q == sink || a & bit == 0 { sink } else { self.next(q, a & !bit) }
            },
        )?;
        dfa.descriptions =
            self.descriptions.iter().cloned().chain([format!("left '{name}'")]).collect();
        Ok(dfa)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scltl::tests::arb_formula;
    use proptest::prelude::*;

    fn abc() -> Vec<String> {
        vec!["a".into(), "b".into(), "c".into()]
    }

    /// Every word of length ≤ `max_len` over `n_letters` letters, depth first, with the DFA
    /// state carried along and the formula evaluated from scratch on each word.
    fn check_all_words(f: &Formula, dfa: &Dfa, props: &[String], max_len: usize) {
        let n_letters = dfa.n_letters() as Letter;
        let mut word: Vec<Letter> = Vec::with_capacity(max_len);
        // Stack of (letter to try next at this depth, DFA state, accepted so far).
        fn rec(
            f: &Formula,
            dfa: &Dfa,
            props: &[String],
            word: &mut Vec<Letter>,
            q: DfaStateId,
            accepted: bool,
            max_len: usize,
            n_letters: Letter,
        ) {
            let direct = f.is_good_prefix(word, props);
            assert_eq!(
                accepted, direct,
                "formula {f}, word {word:?}: DFA {accepted}, direct {direct}"
            );
            if word.len() == max_len {
                return;
            }
            for a in 0..n_letters {
                let t = dfa.next(q, a);
                word.push(a);
                rec(
                    f,
                    dfa,
                    props,
                    word,
                    t,
                    accepted || dfa.kind(t) == StateKind::Accepting,
                    max_len,
                    n_letters,
                );
                word.pop();
            }
        }
        let q0 = dfa.initial();
        rec(f, dfa, props, &mut word, q0, dfa.kind(q0) == StateKind::Accepting, max_len, n_letters);
    }

    #[test]
    fn case_study_formula_has_three_states() {
        let props = vec!["safe".to_string(), "collision".into(), "target".into()];
        let dfa = Dfa::from_formula_text("(safe & !collision) U target", &props).unwrap();
        assert_eq!(dfa.n_states(), 3);
        let q0 = dfa.initial();
        assert_eq!(dfa.kind(q0), StateKind::Active);
        let (safe, coll, target) = (0b001, 0b010, 0b100);
        assert_eq!(dfa.next(q0, safe), q0);
        assert_eq!(dfa.kind(dfa.next(q0, target)), StateKind::Accepting);
        assert_eq!(dfa.kind(dfa.next(q0, safe | coll)), StateKind::Sink);
        assert_eq!(dfa.kind(dfa.next(q0, 0)), StateKind::Sink);
        assert_eq!(dfa.kind(dfa.next(q0, coll | target)), StateKind::Accepting);
        let order = dfa.sweep_order();
        assert_eq!(order, vec![Scc { states: vec![q0], cyclic: true }]);
        check_all_words(&Formula::parse("(safe & !collision) U target").unwrap(), &dfa, &props, 4);
    }

    #[test]
    fn sequencing_gives_sccs_in_reverse_topological_order() {
        // F (a & F b): waiting for a, then waiting for b.
        let dfa = Dfa::from_formula_text("F (a & X F b)", &abc()).unwrap();
        let order = dfa.sweep_order();
        assert_eq!(order.len(), 2);
        assert!(order.iter().all(|s| s.cyclic && s.states.len() == 1));
        // The later obligation (wait for b) comes first.
        let first = order[0].states[0];
        let second = order[1].states[0];
        assert_eq!(second, dfa.initial());
        assert_eq!(dfa.next(second, 0b001), first);
        // X X a is acyclic: a chain of states without loops.
        let chain = Dfa::from_formula_text("X X a", &abc()).unwrap();
        let order = chain.sweep_order();
        assert_eq!(order.len(), 3);
        assert!(order.iter().all(|s| !s.cyclic));
    }

    #[test]
    fn minimisation_merges_equivalent_states() {
        // a | (a & b) is a: 3 states (initial, accepting, sink).
        let dfa = Dfa::from_formula_text("a | (a & X b)", &abc()).unwrap();
        let simple = Dfa::from_formula_text("a", &abc()).unwrap();
        assert_eq!(dfa.n_states(), 3);
        assert_eq!(dfa.next, simple.next);
        // F F a has the language of F a.
        let ffa = Dfa::from_formula_text("F F a", &abc()).unwrap();
        let fa = Dfa::from_formula_text("F a", &abc()).unwrap();
        assert_eq!(ffa.next, fa.next);
        assert_eq!(ffa.kinds, fa.kinds);
    }

    #[test]
    fn unknown_proposition_and_hand_written_automata() {
        let err = Dfa::from_formula_text("a U zz", &abc()).unwrap_err();
        assert!(matches!(err, SynthError::UnknownProposition { ref name, .. } if name == "zz"));
        let err = Dfa::from_formula_text("a U (b", &abc()).unwrap_err();
        assert!(matches!(err, SynthError::Parse(_)));
        // The package-delivery automaton of the reference toolbox (1 empty, 2 carrying,
        // 3 delivered), here 0, 1, 2 with propositions pick-up, lose, deliver.
        let props = vec!["p1".to_string(), "p2".into(), "p3".into()];
        let dfa =
            Dfa::from_transitions(props, 3, DfaStateId::new(0), &[DfaStateId::new(2)], |q, a| {
                match q.index() {
                    0 if a & 1 != 0 => DfaStateId::new(1),
                    0 => DfaStateId::new(0),
                    1 if a & 2 != 0 => DfaStateId::new(0),
                    1 if a & 4 != 0 => DfaStateId::new(2),
                    1 => DfaStateId::new(1),
                    _ => DfaStateId::new(2),
                }
            })
            .unwrap();
        let order = dfa.sweep_order();
        assert_eq!(
            order,
            vec![Scc { states: vec![DfaStateId::new(0), DfaStateId::new(1)], cyclic: true }]
        );
        assert!(dfa.accepts(&[0b001, 0b100]));
        assert!(!dfa.accepts(&[0b001, 0b010, 0b100]));
        assert!(
            Dfa::from_transitions(vec![], 2, DfaStateId::new(0), &[], |_, _| DfaStateId::new(5))
                .is_err()
        );
        let all_sink =
            Dfa::from_transitions(vec![], 2, DfaStateId::new(0), &[], |_, _| DfaStateId::new(1))
                .unwrap();
        assert_eq!(all_sink.kind(DfaStateId::new(0)), StateKind::Sink);
        assert!(all_sink.sweep_order().is_empty());
    }

    #[test]
    fn hand_picked_formulas_match_the_direct_evaluator() {
        for text in [
            "true",
            "a",
            "!a",
            "X a",
            "a U b",
            "!a U (b & X c)",
            "F a & F b",
            "F (a & F (b & F c))",
            "(a U b) | (b U c)",
            "X (a | X !b) U c",
            "X a | X !a",
            "(a & !b) U (c | X X a)",
        ] {
            let f = Formula::parse(text).unwrap();
            let dfa = Dfa::from_formula(&f, &abc()).unwrap();
            check_all_words(&f, &dfa, &abc(), 6);
        }
    }

    /// Moore's refinement (the construction before the partition refinement), as an oracle.
    fn moore_classes(n_letters: usize, next: &[usize], accepting: &[bool]) -> Vec<usize> {
        let n = accepting.len();
        let mut class: Vec<usize> = accepting.iter().map(|&a| usize::from(!a)).collect();
        let mut n_classes = class.iter().copied().max().map_or(0, |m| m + 1);
        loop {
            let mut sigs: BTreeMap<Vec<usize>, usize> = BTreeMap::new();
            let mut new_class = vec![0; n];
            for q in 0..n {
                let mut sig = vec![class[q]];
                sig.extend((0..n_letters).map(|a| class[next[q * n_letters + a]]));
                let len = sigs.len();
                new_class[q] = *sigs.entry(sig).or_insert(len);
            }
            let count = sigs.len();
            class = new_class;
            if count == n_classes {
                return class;
            }
            n_classes = count;
        }
    }

    /// Recursive Tarjan (the construction before the iterative one), as an oracle.
    fn tarjan_recursive(succ: &[Vec<usize>], include: &[bool]) -> Vec<Vec<usize>> {
        struct T<'a> {
            succ: &'a [Vec<usize>],
            index: Vec<usize>,
            low: Vec<usize>,
            on: Vec<bool>,
            stack: Vec<usize>,
            counter: usize,
            out: Vec<Vec<usize>>,
        }
        fn visit(t: &mut T<'_>, v: usize) {
            t.index[v] = t.counter;
            t.low[v] = t.counter;
            t.counter += 1;
            t.stack.push(v);
            t.on[v] = true;
            for k in 0..t.succ[v].len() {
                let w = t.succ[v][k];
                if t.index[w] == usize::MAX {
                    visit(t, w);
                    t.low[v] = t.low[v].min(t.low[w]);
                } else if t.on[w] {
                    t.low[v] = t.low[v].min(t.index[w]);
                }
            }
            if t.low[v] == t.index[v] {
                let mut comp = Vec::new();
                loop {
                    let w = t.stack.pop().unwrap();
                    t.on[w] = false;
                    comp.push(w);
                    if w == v {
                        break;
                    }
                }
                t.out.push(comp);
            }
        }
        let n = succ.len();
        let mut t = T {
            succ,
            index: vec![usize::MAX; n],
            low: vec![0; n],
            on: vec![false; n],
            stack: vec![],
            counter: 0,
            out: vec![],
        };
        for q in 0..n {
            if include[q] && t.index[q] == usize::MAX {
                visit(&mut t, q);
            }
        }
        t.out
    }

    /// Two partitions are the same when they relate the same pairs.
    fn same_partition(a: &[usize], b: &[usize]) -> bool {
        (0..a.len()).all(|p| (0..a.len()).all(|q| (a[p] == a[q]) == (b[p] == b[q])))
    }

    fn arb_table() -> impl Strategy<Value = (usize, Vec<usize>, Vec<bool>)> {
        (1usize..24, 1usize..4).prop_flat_map(|(n, letters)| {
            (
                Just(letters),
                prop::collection::vec(0..n, n * letters),
                prop::collection::vec(any::<bool>(), n),
            )
        })
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 200, ..ProptestConfig::default() })]
        /// The partition refinement finds Moore's partition on random complete DFAs.
        #[test]
        fn partition_refinement_matches_moore((letters, next, acc) in arb_table()) {
            let (fast, count) = refine_partition(letters, &next, &acc);
            let slow = moore_classes(letters, &next, &acc);
            prop_assert!(same_partition(&fast, &slow), "{fast:?} vs {slow:?}");
            prop_assert_eq!(count, slow.iter().copied().max().unwrap() + 1);
        }

        /// The iterative Tarjan gives the recursive one's components, in the same order.
        #[test]
        fn iterative_tarjan_matches_the_recursive_one((letters, next, acc) in arb_table()) {
            let n = acc.len();
            let succ: Vec<Vec<usize>> = (0..n)
                .map(|q| {
                    let mut s: Vec<usize> = next[q * letters..(q + 1) * letters].to_vec();
                    s.sort_unstable();
                    s.dedup();
                    s
                })
                .collect();
            let include: Vec<bool> = acc.iter().map(|a| !a).collect();
            let succ: Vec<Vec<usize>> = succ
                .iter()
                .map(|s| s.iter().copied().filter(|&t| include[t]).collect())
                .collect();
            prop_assert_eq!(tarjan(&succ, &include), tarjan_recursive(&succ, &include));
        }
    }

    #[test]
    fn large_automata_are_refused_at_the_cap_and_fast() {
        let props = vec!["dock".to_string(), "hazard".into()];
        // F (dock & X^k hazard) must remember the last k positions where dock held: 2^k states.
        let t = std::time::Instant::now();
        let text = format!("F (dock & {}hazard)", "X ".repeat(20));
        let err = Dfa::from_formula_text(&text, &props).unwrap_err();
        assert!(matches!(err, SynthError::AutomatonTooLarge { max_states: MAX_STATES, .. }));
        let msg = err.to_string();
        assert!(msg.contains("4096 states") && msg.contains("24 operators"), "{msg}");
        // Below the cap the same family builds (2^k + a few states after minimisation).
        let ok = Dfa::from_formula_text(&format!("F (dock & {}hazard)", "X ".repeat(8)), &props)
            .unwrap();
        assert!(ok.n_states() > 256 && ok.n_states() < 4096, "{}", ok.n_states());
        // A long U chain at the depth limit builds quickly.
        let chain: Vec<&str> =
            (0..250).map(|i| if i % 2 == 0 { "dock" } else { "hazard" }).collect();
        let dfa = Dfa::from_formula_text(&chain.join(" U "), &props).unwrap();
        assert!(dfa.n_states() >= 3);
        assert!(t.elapsed().as_secs_f64() < 20.0, "{:?}", t.elapsed());
        // Hand-written automata obey the same caps.
        assert!(
            Dfa::from_transitions(vec![], MAX_STATES + 1, DfaStateId::new(0), &[], |q, _| q)
                .is_err()
        );
    }

    #[test]
    fn formula_trees_deeper_than_the_limit_are_refused() {
        let mut f = Formula::Prop("a".into());
        for _ in 0..crate::scltl::MAX_DEPTH {
            f = Formula::Next(Box::new(f));
        }
        let err = Dfa::from_formula(&f, &abc()).unwrap_err();
        assert!(matches!(err, SynthError::FormulaTooDeep { depth: 257, max: 256 }), "{err}");
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 24, ..ProptestConfig::default() })]
        /// Language equivalence on every word of length ≤ 6 over three propositions.
        #[test]
        fn dfa_accepts_exactly_the_good_prefixes(f in arb_formula()) {
            let dfa = Dfa::from_formula(&f, &abc()).unwrap();
            check_all_words(&f, &dfa, &abc(), 6);
            // Minimality: no two states share kind and every successor class (Moore's fixpoint).
            let rebuilt = Dfa::minimised(
                dfa.propositions.clone(),
                dfa.n_letters,
                &dfa.next.iter().map(|q| q.index()).collect::<Vec<_>>(),
                dfa.initial.index(),
                &dfa.kinds.iter().map(|k| *k == StateKind::Accepting).collect::<Vec<_>>(),
                &|q| dfa.descriptions[q].clone(),
            );
            prop_assert_eq!(rebuilt.n_states(), dfa.n_states());
        }
    }

    #[test]
    fn invariant_product_rejects_every_letter_without_it() {
        let props = vec!["a".to_string(), "b".to_string()];
        let base = Dfa::from_formula_text("!b U a", &props).unwrap();
        let guarded = base.with_invariant("dom").unwrap();
        assert_eq!(guarded.propositions(), &["a", "b", "dom"]);
        let dom = 0b100;
        // Words over {a, b}: with the invariant everywhere the language is the same.
        for word in [vec![0b01], vec![0b00, 0b01], vec![0b10], vec![0b00, 0b00, 0b11]] {
            let with: Vec<Letter> = word.iter().map(|&l| l | dom).collect();
            assert_eq!(guarded.accepts(&with), base.accepts(&word), "{word:?}");
        }
        // Leaving the domain rejects, also on the letter that would accept; after
        // acceptance nothing matters.
        assert!(!guarded.accepts(&[dom, 0b00]));
        assert!(!guarded.accepts(&[0b01]));
        assert!(guarded.accepts(&[0b01 | dom, 0b00]));
        assert_eq!(guarded.kind(guarded.run(&[0b00])), StateKind::Sink);
        assert!(base.with_invariant("a").is_err());
    }
}
