"""Plants written independently of pneuservo, and the checks that pneuservo's chain gives gains that work on them."""
