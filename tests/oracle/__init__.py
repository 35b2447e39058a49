"""The tests' oracle: an independent, vectorised numpy implementation of the method.

This is the numpy code the package ran before its loops were written once, generic over the plant, and
compiled (fpirhc.method). It is kept here, outside the package, as a reference the one implementation is
compared against, next to the other independent references of the suite (central differences of Psi,
Euler identities, known fixed points, IPOPT's optimum). It reads the package's plain data (plant
parameters, cost and settings dataclasses) and none of its numerical code.
"""
