# The authors' training distribution (equal to test case 3: 50 % flat / 50 % cylinder, full tilt).
name: train
