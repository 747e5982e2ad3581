"""Visual front ends that fill one edge interface: the learned predictor and a KLT baseline."""
