"""Audio: the shared high-pass, spectrogram and bounce-peak features, GCC-PHAT frames and the acoustic localisation of impacts."""
