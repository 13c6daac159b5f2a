//! `worldmodel`: V (convolutional VAE), M (MDN-RNN) and C (controllers), on burn.
