//! tt4 workers
