//! The columns of a run's samples by name: indices into [`Sample::values`], resolved at compile
//! time, for whatever reads a row (the plots, the summary, the sample files, the diff).

use skidsim_model::sample::Sample;

/// The index of a column of [`Sample::values`], resolved at compile time so that a renamed
/// column breaks the build rather than a plot.
pub const fn column(name: &str) -> usize {
    let mut i = 0;
    while i < Sample::COLUMNS.len() {
        if str_eq(Sample::COLUMNS[i], name) {
            return i;
        }
        i += 1;
    }
    panic!("not a column of Sample::COLUMNS");
}

/// [`column`] for several names.
pub const fn columns<const N: usize>(names: [&str; N]) -> [usize; N] {
    let mut out = [0; N];
    let mut i = 0;
    while i < N {
        out[i] = column(names[i]);
        i += 1;
    }
    out
}

const fn str_eq(a: &str, b: &str) -> bool {
    let (a, b) = (a.as_bytes(), b.as_bytes());
    if a.len() != b.len() {
        return false;
    }
    let mut i = 0;
    while i < a.len() {
        if a[i] != b[i] {
            return false;
        }
        i += 1;
    }
    true
}
