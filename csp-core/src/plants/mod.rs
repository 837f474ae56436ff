//! `no_std` plant dynamics shared by host training and the device, so the closed loop on the
//! microcontroller runs the very code the trainer learned on.

pub mod cartpole;
