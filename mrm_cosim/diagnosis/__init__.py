"""Model versus measurement: synthetic data, residuals that isolate causes, diagnosis, repair.

``synth`` makes measurement files with hidden effects; ``residuals`` computes the equation-error
residuals of the dual-encoder arm (motor side, link side, current); ``candidates`` turns every
effect of the vocabulary into regressors of those residuals; ``diagnose`` ranks them;
``improve`` fits the chosen effects on the first 70 % of a file and scores the last 30 %.
"""
