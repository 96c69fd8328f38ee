//! Safety: the governor between every computed joint command and the wire (issue 5).

pub mod governor;
