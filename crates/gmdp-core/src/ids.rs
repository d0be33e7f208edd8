//! Typed indices of finite models.
//!
//! A cell of an abstraction is a [`StateId`], an input is an [`InputId`], a DFA state is a
//! [`DfaStateId`]; a state of the DFA product is a [`ProductState`], never a bare pair.
//! All are `u32`: 4.29·10⁹ cells, where the paper's case study needs 3.27·10⁸.
//! A flattened product index is computed on the fly in `u64`.

macro_rules! typed_id {
    ($(#[$meta:meta])* $name:ident) => {
        $(#[$meta])*
        #[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Default)]
        #[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
        pub struct $name(u32);

        impl $name {
            /// The id of raw index `index`.
            ///
            /// # Panics
            /// If `index` does not fit in `u32` (a caller bug: sizes are checked when models
            /// are built).
            #[inline]
            pub fn new(index: usize) -> Self {
                match u32::try_from(index) {
                    Ok(raw) => Self(raw),
                    Err(_) => panic!(concat!(stringify!($name), " index {} exceeds u32"), index),
                }
            }

            /// The id from its raw `u32`.
            #[inline]
            pub const fn from_raw(raw: u32) -> Self {
                Self(raw)
            }

            /// The raw index, for indexing side tables.
            #[inline]
            pub const fn index(self) -> usize {
                self.0 as usize
            }

            /// The raw `u32`.
            #[inline]
            pub const fn raw(self) -> u32 {
                self.0
            }
        }

        impl std::fmt::Display for $name {
            fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                write!(f, "{}", self.0)
            }
        }
    };
}

typed_id!(
    /// A state of a finite model (a cell of a grid abstraction).
    StateId
);
typed_id!(
    /// An input of a finite model (a point of a gridded input space).
    InputId
);
typed_id!(
    /// A state of a deterministic finite automaton.
    DfaStateId
);

/// A state of the product of a finite model with a DFA.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct ProductState {
    /// The model state.
    pub state: StateId,
    /// The automaton state.
    pub dfa: DfaStateId,
}

impl ProductState {
    /// The flattened index `dfa · n_states + state`, in `u64` so that it never overflows.
    #[inline]
    pub fn flat(self, n_states: usize) -> u64 {
        self.dfa.raw() as u64 * n_states as u64 + self.state.raw() as u64
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_flat_index() {
        let s = StateId::new(7);
        assert_eq!(s.index(), 7);
        assert_eq!(StateId::from_raw(7), s);
        let p = ProductState { state: s, dfa: DfaStateId::new(2) };
        assert_eq!(p.flat(10), 27);
        assert_eq!(
            ProductState { state: StateId::new(u32::MAX as usize), dfa: DfaStateId::new(3) }
                .flat(u32::MAX as usize + 1),
            3 * (u32::MAX as u64 + 1) + u32::MAX as u64
        );
    }
}
