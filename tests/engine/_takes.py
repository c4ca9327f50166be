"""The AnimFace takes (samples/animface) the clean-up tests read, by name."""

TAKES = ("Cheeks", "Eyebrows", "Jaw", "Nose")
