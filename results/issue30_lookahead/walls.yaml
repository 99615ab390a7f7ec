base: predictive-v4
tracking: {prediction: walls}
