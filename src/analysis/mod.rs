//! Gain synthesis and DoS-tolerance analysis (DESIGN section 5): an LMI layer over clarabel's
//! PSD cones, the thesis's (3.38) synthesis stated soundly, the mode matrices taken from the
//! simulator, and the switched-system certificate.

pub mod cascade;
pub mod certificate;
pub mod lmi;
pub mod lyapunov;
pub mod modes;
pub mod synthesis;
