"""Speed figures: benches and the headless browser they use."""
