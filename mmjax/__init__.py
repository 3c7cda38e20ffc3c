"""mmjax: MetaMorph universal controllers, trained end to end on device with JAX and MJX."""
