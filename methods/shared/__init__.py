"""What the method families share: the loader of the authors' checkouts and the shims of the
libraries their code imports but that do not install here, mixed precision's casts, and the
external-results method. A family imports another family's code only through this package."""
