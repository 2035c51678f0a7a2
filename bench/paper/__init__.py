"""The paper's simulations: closed loop, reproduction, the real-robot loop, figures."""
