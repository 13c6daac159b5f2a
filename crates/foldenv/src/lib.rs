//! `foldenv`: the ClothFold task on top of `clothsim`.
