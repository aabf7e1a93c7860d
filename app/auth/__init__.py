"""User login (OAuth2 password flow) and who-am-I."""
