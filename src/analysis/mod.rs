//! Gain synthesis and DoS-tolerance analysis (DESIGN section 5): an LMI layer over clarabel's
//! PSD cones and the thesis's (3.38) synthesis stated soundly.

pub mod lmi;
pub mod synthesis;
