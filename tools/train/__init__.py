"""Training: models and priors built from data (eigenfaces, face verifier, leg classifier, skin locus)."""
